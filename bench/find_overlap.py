"""Bench: how much of a target's view a homing's final image verifies, at true arrivals and at look-alikes.

A homing ends "within tolerance" wherever the image matches the target image well enough to localise
against it, so also at a look-alike: the same box face seen from the box's other side. What tells the two
apart is the share of the target image's features above the horizon that reappear in place in the final
image (`frontend.target_match.view_overlap`): a true arrival sees the whole view again, a look-alike only the
repeated part. This bench renders every target of every shipped world from arrivals inside the homing
tolerance (both cameras, the realistic one with its tilt as calibrated) and from the known look-alikes, and
prints both distributions next to `MissionConfig.min_find_overlap`
(`docs/decisions/0044-a-find-must-show-the-whole-view.md`). The same arrivals once more after all of each
world's `[[changes]]` (lighting, a new print, a moved box), against the images taken before: what a later
session's graph edges and navigation see, against `MissionConfig.min_arrival_overlap`, the floor of every
arrival at an estimate (`docs/decisions/0052-every-arrival-shows-its-view.md`). The return to the reference
(`docs/decisions/0046-retries-and-the-references-whole-view.md`): reference-like views, the start position at
the room scan's 12 headings, with arrivals inside the tolerance, and the known reference look-alike.

    python -m bench.find_overlap --json OUT [--arrivals N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result
from frontend.features import extract, match
from frontend.homing_types import HomingConfig
from frontend.target_match import view_overlap
from service.mission.config import MissionConfig
from service.sim.robot import SimRobot
from service.sim.world import SHIPPED_WORLDS, load_world, shipped_world_path

LOOK_ALIKES = (
    ("cluttered", 6, (6.63, 2.10, math.radians(-179.3)), "the box it faces, seen from the other long side"),
)
"""(world, target, pose, what): poses a mission homed onto as the target, with the same texture in view."""
REFERENCE_LOOK_ALIKES = (
    ("three_rooms", (2.117, 2.011, math.radians(-145.06)), (8.061, 3.823, math.radians(-144.79)),
     "seed 0's reference (realistic), seen from room C's stone wall at the same heading"),
)
"""(world, reference pose, pose, what): poses a mission's return homed onto as its reference."""
REFERENCE_HEADINGS = 12
"""reference-like views: the start position at the room scan's 12 headings (its reference is one of them)."""
PERCENTILES = (0, 5, 50)


def _overlap(sim: SimRobot, cam, target_features, pose) -> float:
    fc = extract(sim.render_at(pose))
    return view_overlap(cam, fc, target_features, match(fc, target_features, ratio=HomingConfig().ratio))


def _camera(sim: SimRobot, profile: str):
    if profile == "ideal":
        return sim.camera
    true = sim.profile.camera  # the tilt as calibrated (`visnav calibrate-camera` gets it to 0.03 deg)
    return sim.camera.with_tilt(true.pitch_rad, true.roll_rad)


def _arrival(rng, tol: HomingConfig, pose) -> tuple[float, float, float]:
    """A pose inside the homing tolerance of `pose` (uniform in position and heading)."""
    dx, dy = rng.uniform(-tol.pos_tol_m, tol.pos_tol_m, 2)
    dth = rng.uniform(-tol.yaw_tol_rad, tol.yaw_tol_rad)
    return float(pose[0] + dx), float(pose[1] + dy), float(pose[2] + dth)


def _percentiles(x: np.ndarray) -> dict[str, float]:
    """PERCENTILES of `x` keyed "0", "5", "50", rounded to 3 places."""
    return dict(zip(map(str, PERCENTILES), np.percentile(x, PERCENTILES).round(3).tolist()))


def run(arrivals: int, seed: int = 0) -> dict:
    tol = HomingConfig()
    rng = np.random.default_rng(seed)
    rng_ref = np.random.default_rng(seed + 1)  # its own draws: the targets' arrivals stay those of before
    true_rows, alike_rows, changed_rows, ref_rows, changed_ref_rows = [], [], [], [], []
    for profile in ("ideal", "realistic"):
        for wn in SHIPPED_WORLDS:
            world = load_world(shipped_world_path(wn))
            sim = SimRobot(world, profile, seed=seed)
            cam = _camera(sim, profile)
            feats = {tid: extract(im) for tid, im in sim.target_images().items()}
            for t in world.targets:
                for _ in range(arrivals):
                    pose = _arrival(rng, tol, (t.x, t.y, t.theta))
                    v = _overlap(sim, cam, feats[t.target_id], pose)
                    true_rows.append({"camera": profile, "world": wn, "target": t.target_id, "pose": pose,
                                      "overlap": v})
            x0, y0, th0 = world.start_pose
            for k in range(REFERENCE_HEADINGS):
                ref = (x0, y0, th0 + 2 * math.pi * k / REFERENCE_HEADINGS)
                feats[("ref", k)] = extract(sim.render_at(ref))
                for _ in range(arrivals):
                    pose = _arrival(rng_ref, tol, ref)
                    ref_rows.append({"camera": profile, "world": wn, "target": ("ref", k), "pose": pose,
                                     "overlap": _overlap(sim, cam, feats[("ref", k)], pose)})
            for lw, tid, pose, what in LOOK_ALIKES:
                if lw == wn:
                    v = _overlap(sim, cam, feats[tid], pose)
                    alike_rows.append({"camera": profile, "world": wn, "target": tid, "what": what, "overlap": v})
            for lw, ref, pose, what in REFERENCE_LOOK_ALIKES:
                if lw == wn:
                    v = _overlap(sim, cam, extract(sim.render_at(ref)), pose)
                    alike_rows.append({"camera": profile, "world": wn, "target": "ref", "what": what, "overlap": v})
            sim.apply_changes()  # the target images (and the reference) stay as they were taken
            for rows, out in ((true_rows, changed_rows), (ref_rows, changed_ref_rows)):
                for r in [r for r in rows if r["camera"] == profile and r["world"] == wn]:
                    out.append({**r, "overlap": _overlap(sim, cam, feats[r["target"]], r["pose"])})
    return {"true": true_rows, "look_alike": alike_rows, "changed": changed_rows, "reference": ref_rows,
            "reference_changed": changed_ref_rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="OUT")
    ap.add_argument("--arrivals", type=int, default=3, help="arrivals per target and camera")
    args = ap.parse_args(argv)
    res = run(args.arrivals)
    floor = MissionConfig().min_find_overlap
    t = np.array([r["overlap"] for r in res["true"]])
    a = np.array([r["overlap"] for r in res["look_alike"] if r["target"] != "ref"])
    ra = np.array([r["overlap"] for r in res["look_alike"] if r["target"] == "ref"])
    rfloor = MissionConfig().min_arrival_overlap
    pct = _percentiles(t)
    worst = min(res["true"], key=lambda r: r["overlap"])
    print(f"true arrivals: {t.size} ({args.arrivals} per target, {len(SHIPPED_WORLDS)} worlds, both cameras); "
          f"overlap min {pct['0']:.2f} (world {worst['world']} target {worst['target']}, {worst['camera']}), "
          f"p5 {pct['5']:.2f}, median {pct['50']:.2f}")
    for r in res["look_alike"]:
        print(f"look-alike: {r['world']} target {r['target']} ({r['what']}, {r['camera']}): {r['overlap']:.2f}")
    c = np.array([r["overlap"] for r in res["changed"]])
    cpct = _percentiles(c)
    print(f"min_find_overlap {floor:.2f}: true arrivals under it {int((t < floor).sum())}, "
          f"look-alikes at or over it {int((a >= floor).sum())}")
    print(f"the same arrivals after the worlds' changes: overlap min {cpct['0']:.2f}, p5 {cpct['5']:.2f}, "
          f"median {cpct['50']:.2f}; under the floor {int((c < floor).sum())} of {c.size}, under "
          f"min_arrival_overlap {int((c < rfloor).sum())}")
    rt = np.array([r["overlap"] for r in res["reference"]])
    rc = np.array([r["overlap"] for r in res["reference_changed"]])
    rpct = _percentiles(rt)
    rcpct = _percentiles(rc)
    rworst = min(res["reference"], key=lambda r: r["overlap"])
    print(f"reference-like views (the start position at {REFERENCE_HEADINGS} headings), {rt.size} arrivals: overlap "
          f"min {rpct['0']:.2f} (world {rworst['world']} heading {rworst['target'][1]}, {rworst['camera']}), "
          f"p5 {rpct['5']:.2f}, median {rpct['50']:.2f}; after the changes: min {rcpct['0']:.2f}, p5 {rcpct['5']:.2f}")
    print(f"min_arrival_overlap {rfloor:.2f}: reference arrivals under it {int((rt < rfloor).sum())} (after the "
          f"changes {int((rc < rfloor).sum())}), reference look-alikes at or over it {int((ra >= rfloor).sum())}")
    Path(args.json).write_text(json.dumps(res, indent=2, default=str))
    figures = {"true_arrivals": int(t.size), "true_overlap_min": pct["0"], "true_overlap_p5": pct["5"],
               "true_overlap_median": pct["50"], "look_alike_overlap_max": float(a.max()),
               "min_find_overlap": floor, "true_under_floor": int((t < floor).sum()),
               "look_alikes_over_floor": int((a >= floor).sum()), "changed_overlap_min": cpct["0"],
               "changed_overlap_p5": cpct["5"], "changed_overlap_median": cpct["50"],
               "changed_under_floor": int((c < floor).sum()),
               "changed_under_arrival_floor": int((c < rfloor).sum()), "reference_arrivals": int(rt.size),
               "reference_overlap_min": rpct["0"], "reference_overlap_p5": rpct["5"],
               "reference_overlap_median": rpct["50"], "min_arrival_overlap": rfloor,
               "reference_under_floor": int((rt < rfloor).sum()), "reference_changed_overlap_min": rcpct["0"],
               "reference_changed_under_floor": int((rc < rfloor).sum()),
               "reference_look_alike_overlap_max": float(ra.max())}
    write_result("find_overlap", command_line("find_overlap", argv), figures, headline(
        figure="share of the target's view in place: true arrival (min) vs look-alike (max)", unit="",
        ours=pct["0"], peer_name="look-alike", peer=float(a.max()), target=f"min > {floor} > look-alike"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
