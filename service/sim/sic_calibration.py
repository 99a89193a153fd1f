"""The single-image-cover experiment (seed slides 20-22) driven in the simulator: `visnav calibrate-sic`.

Around reference images at several distances from a wall, views are taken on a grid of offsets
(dx, dy, dtheta) in the reference's body frame, the real target matcher scores them, and
`service.mission.sic.fit_table` pools them into the distance-normalised table the planner loads
(`service/data/sic.json`, with the command that made it and its raw views).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from frontend.features import extract
from frontend.target_match import TargetMatcher, TargetThresholds
from service.mission.roommap import grid_from_segments
from service.mission.sic import DATA_PATH, MAYBE, SAMPLE_BOX, YES, SicSample, SingleImageCover, fit_table
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

log = logging.getLogger(__name__)


def _truth_room(world, resolution_m: float = 0.05):
    segs = np.asarray(world.wall_segments(), float).reshape(-1, 4)
    obst = [np.asarray(p, float) for p in world.obstacle_footprints()]
    xmin, ymin, xmax, ymax = world.bounds
    sx, sy, _ = world.start_pose
    return grid_from_segments(np.concatenate([segs, np.asarray(world.obstacle_segments(), float).reshape(-1, 4)]),
                              obst, (xmin - 0.2, ymin - 0.2, xmax + 0.2, ymax + 0.2), resolution_m, 0.0, (sx, sy))


def reference_poses(world, distances_m, per_distance: int, rng: np.random.Generator, min_features: int = 400):
    """Reference poses facing a textured scene at about each distance (truth; calibration only)."""
    room = _truth_room(world)
    sim = SimRobot(world, "ideal", seed=int(rng.integers(1 << 30)))
    out = []
    for D in distances_m:
        got, tries = 0, 0
        while got < per_distance and tries < 4000:
            tries += 1
            x, y = rng.uniform(world.bounds[:2], world.bounds[2:])
            th = rng.uniform(-math.pi, math.pi)
            if not world.is_free(x, y, 0.3):
                continue
            d = room.ray_distance(x, y, th)
            # the whole field of view should see the scene at about D (a frontal-ish wall)
            ds = [room.ray_distance(x, y, th + a) * math.cos(a) for a in (-0.4, 0.0, 0.4)]
            if abs(d - D) > 0.1 * D or max(ds) - min(ds) > 0.25 * D:
                continue
            sim.teleport((x, y, th))
            if len(extract(sim.capture())) < min_features:
                continue
            out.append(((float(x), float(y), float(th)), float(d)))
            got += 1
    return out


def sample_views(world, ref_pose, dist_m: float, n: int, rng: np.random.Generator, box=SAMPLE_BOX,
                 camera_profile: str = "ideal", seed: int = 0) -> list[SicSample]:
    """Views at random offsets around one reference pose, scored by the real target matcher.

    `box` is (u_back, u_fwd, |v|, |dtheta| deg) as `SAMPLE_BOX`, or a symmetric (|u|, |v|, |dtheta| deg).
    """
    sim = SimRobot(world, camera_profile, seed=seed)
    sim.teleport(ref_pose)
    ref = extract(sim.capture())
    matcher = TargetMatcher({0: ref}, sim.camera)
    x0, y0, t0 = ref_pose
    c, s = math.cos(t0), math.sin(t0)
    out = []
    if len(box) == 3:  # symmetric (|u|, |v|, |t deg|)
        box = (box[0], box[0], box[1], box[2])
    back, fwd, vmax, tmax = box
    while len(out) < n:
        # denser near the reference (the heading boundary lies close to it); u backwards and forwards alike
        u, v, t = rng.uniform(-1, 1, 3) ** 2 * np.sign(rng.uniform(-1, 1, 3))
        u = u * (back if u < 0 else fwd)
        dx, dy, dth = u * dist_m, v * vmax * dist_m, math.radians(t * tmax)
        x, y = x0 + c * dx - s * dy, y0 + s * dx + c * dy
        if not world.is_free(x, y, 0.2):
            continue
        sim.teleport((x, y, t0 + dth))
        m = matcher.score_one(extract(sim.capture()), 0)
        out.append(SicSample(dx, dy, dth, dist_m, float(m.score), int(m.level.value)))
    return out


def calibrate(worlds=("room", "small"), distances_m=(1.0, 1.5, 2.0, 3.0), refs_per_distance: int = 2,
              views_per_ref: int = 150, seed: int = 0, command: str = "") -> SingleImageCover:
    """The experiment of slides 20-22 in the simulator; returns the fitted distance-normalised SIC."""
    rng = np.random.default_rng(seed)
    samples: list[SicSample] = []
    t0 = time.perf_counter()
    used = []
    for wname in worlds:
        world = load_world(shipped_world_path(wname))
        refs = reference_poses(world, distances_m, refs_per_distance, rng)
        for pose, d in refs:
            s = sample_views(world, pose, d, views_per_ref, rng, seed=int(rng.integers(1 << 30)))
            # bin the reference's distance to the nominal one for the scaling fit
            nominal = min(distances_m, key=lambda D: abs(D - d))
            samples += [SicSample(x.dx_m, x.dy_m, x.dtheta_rad, x.dist_m, x.score, x.level) for x in s]
            used.append({"world": wname, "pose": [round(v, 3) for v in pose], "dist_m": round(d, 3),
                         "nominal_m": nominal, "yes": sum(x.level == YES for x in s),
                         "maybe": sum(x.level == MAYBE for x in s), "views": len(s)})
            log.info("SIC reference %s %s at %.2f m: %d Yes, %d Maybe of %d views (%.0f s)", wname,
                     np.round(pose, 2), d, used[-1]["yes"], used[-1]["maybe"], len(s), time.perf_counter() - t0)
    # slide 21: the cover's size is linear in the distance. Check it: Yes extent per nominal distance, over
    # the views of the core box |dx| <= D, |dy| <= 0.8 D that fits in the rooms at every distance (further
    # back the room's own walls cut the offsets at 3 m, not the matcher)
    ext = []
    for D in distances_m:
        group = [s for s, u in zip(_group(samples, used), used) if u["nominal_m"] == D]
        flat = [x for g in group for x in g if abs(x.dx_m) <= x.dist_m and abs(x.dy_m) <= 0.8 * x.dist_m]
        if flat:
            ys = [x for x in flat if x.level >= YES]
            if len(ys) >= 3:
                ext.append((D, float(np.sqrt(np.mean([x.dx_m ** 2 + x.dy_m ** 2 for x in ys])))))
    scaling = {}
    if len(ext) >= 2:
        Ds, Es = np.array(ext).T
        A = np.stack([Ds, np.ones_like(Ds)], 1)
        (a, b), *_ = np.linalg.lstsq(A, Es, rcond=None)
        pred = A @ [a, b]
        r2 = 1.0 - float(np.sum((Es - pred) ** 2) / max(np.sum((Es - Es.mean()) ** 2), 1e-12))
        scaling = {"yes_rms_offset_m": [[float(d), round(float(e), 4)] for d, e in ext],
                   "slope": round(float(a), 4), "intercept_m": round(float(b), 4), "r2": round(r2, 3)}
    u, v, t, levels = fit_table(samples)
    prov = {"command": command or "visnav calibrate-sic", "seed": seed, "worlds": list(worlds),
            "distances_m": list(distances_m), "views": len(samples), "references": used,
            "matcher": "frontend.target_match.TargetMatcher (default thresholds)",
            "thresholds": _thresholds(),
            "wall_s": round(time.perf_counter() - t0, 1),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    return SingleImageCover(u, v, t, levels, min_dist_m=min(distances_m) * 0.5, max_dist_m=max(distances_m) * 2.0,
                            scaling=scaling, provenance=prov), samples


def _thresholds() -> dict:
    return {k: v for k, v in asdict(TargetThresholds()).items() if isinstance(v, (int, float))}


def _group(samples, used):
    out, k = [], 0
    for u in used:
        out.append(samples[k:k + u["views"]])
        k += u["views"]
    return out


def calibrate_sic_main(args: argparse.Namespace) -> int:
    """`visnav calibrate-sic [--world W[,W2]] [--seed S] [--out PATH] [--quick]`: regenerate the SIC table."""
    worlds = tuple((getattr(args, "world", None) or "room,small").split(","))
    seed = int(getattr(args, "seed", None) or 0)
    quick = bool(getattr(args, "quick", False))
    out = Path(getattr(args, "out", None) or DATA_PATH)
    cmd = "visnav calibrate-sic" + (f" --world {','.join(worlds)}" if getattr(args, "world", None) else "") + \
        (f" --seed {seed}" if getattr(args, "seed", None) else "") + (" --quick" if quick else "")
    sic, samples = calibrate(worlds, refs_per_distance=1 if quick else 2, views_per_ref=40 if quick else 160,
                             seed=seed, command=cmd)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = sic.to_json()
    # the raw views ride along (not read by the planner): the table can be refitted or checked without rerunning
    doc["samples"] = {"columns": ["dx_m", "dy_m", "dtheta_deg", "dist_m", "level"],
                      "rows": [[round(x.dx_m, 3), round(x.dy_m, 3), round(math.degrees(x.dtheta_rad), 2),
                                round(x.dist_m, 3), int(x.level)] for x in samples]}
    out.write_text(json.dumps(doc))
    ux, vx, tx = sic.extent(YES)
    print(f"SIC from {len(samples)} views: Yes half-extent |dx/D| {ux:.2f}, |dy/D| {vx:.2f}, "
          f"|dtheta| {math.degrees(tx):.0f} deg; scaling {sic.scaling}; written to {out}")
    return 0
