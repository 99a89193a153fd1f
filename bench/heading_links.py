"""Bench: the room scan's heading links (slide 24), measured against simulator truth.

Room estimation turns between its 12 stereo pairs: image A at one heading,
a 0.3 m stereo step sideways and back, then a 30-degree turn to the next A.
Consecutive A images are therefore a 30-degree rotation with the stereo
step's return error as baseline (1-3 cm), a case between a pure rotation and
a planar motion. This bench drives exactly that manoeuvre on the simulated
robot (shipped worlds, random free poses, odometry noise on) and scores the
two estimates of the heading change a link could use:
- `planar`: the planar relative pose (`frontend.target_match.relpose_between`,
  what `room_estimation` uses), gated like the scan (within 15 deg of 30);
- `azimuth`: the azimuth shift of a pure rotation
  (`service.mission.visual_odometry.rotation_between`), exact only at zero baseline.
Printed: error percentiles (deg), the estimators' own sigmas, and |error| / sigma
(the `HEADING_LINK_SIGMA_FLOOR_RAD` of `room_estimation` comes from these curves).

    python -m bench.heading_links --json OUT [--pairs N] [--camera ideal|realistic]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result
from frontend.features import extract
from frontend.target_match import relpose_between
from service.mission.room_estimation import HEADING_LINK_SIGMA_FLOOR_RAD
from service.mission.visual_odometry import rotation_between
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path
from visnav.se2 import wrap_angle

WORLDS = ("room", "two_rooms", "small")
STEP_DEG = 30.0
BASELINE_M = 0.3
GATE_DEG = 15.0
PERCENTILES = (50, 68, 90, 95, 99)


def scan_step(sim: SimRobot) -> tuple:
    """Image A, the stereo step out and back, the turn to the next heading, image A'; returns both and truth."""
    fa = extract(sim.capture())
    pa = sim.true_pose
    sim.move(math.pi / 2, BASELINE_M)
    sim.move(-math.pi / 2, 0.0)
    sim.move(-math.pi / 2, BASELINE_M)
    sim.move(math.pi / 2 + math.radians(STEP_DEG), 0.0)
    fb = extract(sim.capture())
    pb = sim.true_pose
    return fa, fb, wrap_angle(pb[2] - pa[2]), math.hypot(pb[0] - pa[0], pb[1] - pa[1])


def run(camera_profile: str, pairs_per_world: int, seed: int = 3) -> dict:
    err = {"planar": [], "azimuth": []}
    sig = {"planar": [], "azimuth": []}
    dists = []
    for wn in WORLDS:
        world = load_world(shipped_world_path(wn))
        sim = SimRobot(world, camera_profile, seed=seed)
        cam = sim.camera
        if camera_profile != "ideal":
            true = sim.profile.camera  # the tilt as calibrated (`visnav calibrate-camera` gets it to 0.03 deg)
            cam = cam.with_tilt(true.pitch_rad, true.roll_rad)
        rng = np.random.default_rng([seed, len(wn)])
        xmin, ymin, xmax, ymax = world.bounds
        for _ in range(pairs_per_world):
            while True:
                x, y = rng.uniform([xmin, ymin], [xmax, ymax])
                p = np.array([[x, y]])
                if world.inside_rooms(p)[0] and world.distance_to_nearest(p)[0] > 0.7:
                    break
            sim.teleport((float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
            fa, fb, dth, dist = scan_step(sim)
            dists.append(dist)
            r = rotation_between(cam, fa, fb)
            if r is not None:
                err["azimuth"].append(math.degrees(wrap_angle(r[0] - dth)))
                sig["azimuth"].append(math.degrees(r[1]))
            _, rel = relpose_between(cam, fa, fb)
            if rel.valid and abs(wrap_angle(rel.dtheta_rad - math.radians(STEP_DEG))) < math.radians(GATE_DEG):
                err["planar"].append(math.degrees(wrap_angle(rel.dtheta_rad - dth)))
                sig["planar"].append(math.degrees(rel.sigma_dtheta_rad))
    n = len(dists)
    out: dict = {"camera": camera_profile, "steps": n, "baseline_cm_median": 100 * float(np.median(dists)),
                 "baseline_cm_p90": 100 * float(np.percentile(dists, 90)),
                 "sigma_floor_deg": math.degrees(HEADING_LINK_SIGMA_FLOOR_RAD)}
    for k in err:
        e, s = np.abs(np.array(err[k])), np.array(sig[k])
        pct = np.percentile(e, PERCENTILES).round(3).tolist()
        floor_deg = math.degrees(HEADING_LINK_SIGMA_FLOOR_RAD)
        out[k] = {"answered": int(e.size), "err_deg_percentiles": dict(zip(map(str, PERCENTILES), pct)),
                  "own_sigma_deg_median": float(np.median(s)),
                  "z_own_p90": float(np.percentile(e / s, 90)),
                  "z_floored_p90": float(np.percentile(e / np.maximum(s, floor_deg), 90))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="OUT")
    ap.add_argument("--pairs", type=int, default=35, help="scan steps per world")
    ap.add_argument("--camera", choices=("ideal", "realistic"), default=None, help="default: both")
    args = ap.parse_args(argv)
    res = [run(c, args.pairs) for c in ((args.camera,) if args.camera else ("ideal", "realistic"))]
    for r in res:
        print(f"{r['camera']}: {r['steps']} scan steps, baseline {r['baseline_cm_median']:.1f} cm median "
              f"({r['baseline_cm_p90']:.1f} p90); sigma floor {r['sigma_floor_deg']:.2f} deg")
        for k in ("planar", "azimuth"):
            q = r[k]
            print(f"  {k:8s} answered {q['answered']:3d}  |err| p{'/p'.join(map(str, PERCENTILES))} "
                  f"{' / '.join(f'{v:.3f}' for v in q['err_deg_percentiles'].values())} deg; own sigma "
                  f"{q['own_sigma_deg_median']:.4f} deg, |err|/sigma p90 {q['z_own_p90']:.1f} (floored: "
                  f"{q['z_floored_p90']:.2f})")
    Path(args.json).write_text(json.dumps(res, indent=2))
    figures = {}
    for r in res:
        for k in ("planar", "azimuth"):
            p = r[k]["err_deg_percentiles"]
            figures.update({f"{r['camera']}_{k}_err_deg_p68": p["68"], f"{r['camera']}_{k}_err_deg_p90": p["90"],
                            f"{r['camera']}_{k}_own_sigma_deg_median": r[k]["own_sigma_deg_median"],
                            f"{r['camera']}_{k}_z_own_p90": r[k]["z_own_p90"],
                            f"{r['camera']}_{k}_z_floored_p90": r[k]["z_floored_p90"]})
    first = res[0]
    write_result("heading_links", command_line("heading_links", argv), figures, headline(
        figure=f"heading step |error| p90 ({first['camera']} camera)", unit="deg",
        ours=first["planar"]["err_deg_percentiles"]["90"], peer_name="azimuth shift",
        peer=first["azimuth"]["err_deg_percentiles"]["90"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
