"""Homing from near the target: every target of every shipped world, from six starts round its pose.

A mission's homings mostly start near the target: at the estimate, after an approach, after an overshoot.
Each target is homed onto from starts 0.1 m in front of its pose, 0.15 m behind it, 0.1 m to either
side, and 0.5 m and 0.8 m behind it, turned 0-15 degrees (a start off the free space is left out), with
the ideal camera and the realistic one (mount tilt calibrated first, as `bench.homing` does). The peer, in
the same run and from the same starts: the thesis' forward step (`HomingConfig.step_back_to_target_behind`
False), which steps towards the view the target faces even when the target is behind the robot.

    python -m bench.homing_near --json OUT [--worlds W,..] [--cameras ideal,realistic]

A run succeeds when `home` reports success and the true final pose is within 0.05 m and 1 degree of the
target's; a false success is a reported success more than 0.08 m off. Keys: `runs`, `success_rate`,
`false_success_rate`, `images_median`, the same prefixed `forward_only_`, and `<world>_success_rate` /
`<world>_forward_only_success_rate` per world.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.homing import run_one
from bench.results import command_line, headline, write_result
from frontend.calibration import calibrate_tilt
from frontend.features import extract
from frontend.homing import HomingConfig
from service.sim.robot import SimRobot
from service.sim.world import SHIPPED_WORLDS, load_world, shipped_world_path
from visnav.se2 import wrap_angle

STARTS = ((0.10, 0.0, 0.0), (-0.15, 0.0, 5.0), (0.0, 0.10, 0.0), (0.0, -0.10, -5.0), (-0.8, 0.2, 15.0),
          (-0.5, -0.15, -10.0))
"""(ahead m, left m, heading offset deg) of each start in the target's frame."""
POS_TOL_M = 0.05
YAW_TOL_DEG = 1.0
FALSE_M = 0.08


def _camera(world, profile: str, seed: int):
    robot = SimRobot(world, camera_profile=profile, seed=seed)
    if profile == "ideal":
        return robot.camera
    cal_robot = SimRobot(world, camera_profile=profile, seed=seed)
    return calibrate_tilt(cal_robot, cal_robot.camera).apply(robot.camera)


def run_world(name: str, profiles: list[str], variants: dict[str, HomingConfig]) -> list[dict]:
    world = load_world(shipped_world_path(name))
    rows = []
    for profile in profiles:
        cam = _camera(world, profile, 0)
        for t in world.targets:
            for k, (ahead, left, dth_deg) in enumerate(STARTS):
                c, s = math.cos(t.theta), math.sin(t.theta)
                heading = wrap_angle(t.theta + math.radians(dth_deg))
                start = (t.x + ahead * c - left * s, t.y + ahead * s + left * c, heading)
                if not world.is_free(start[0], start[1]):
                    continue
                tf = None  # the target image's features: the same for every variant (same world and seed)
                for variant, cfg in variants.items():
                    robot = SimRobot(world, camera_profile=profile, seed=k)  # a fresh robot: the same noise
                    if tf is None:
                        tf = extract(robot.target_images()[t.target_id])
                    r = run_one(robot, cam, t, start, tf, cfg)
                    good = r["reported_success"] and r["pos_err_m"] < POS_TOL_M and r["yaw_err_deg"] < YAW_TOL_DEG
                    rows.append(dict(world=name, camera=profile, target=t.target_id, start=k, variant=variant,
                                     good=bool(good), false=bool(r["reported_success"] and r["pos_err_m"] > FALSE_M),
                                     pos_err_m=r["pos_err_m"], images=r["images"], reason=r["reason"]))
                ours, peer = rows[-2]["good"], rows[-1]["good"]
                print(f"{name} {profile} target {t.target_id} start {k}: ours {'ok' if ours else 'FAIL'}, "
                      f"forward only {'ok' if peer else 'FAIL'}", flush=True)
    return rows


def summarise(rows: list[dict], worlds: list[str]) -> dict:
    out: dict = {}
    for variant, prefix in (("ours", ""), ("forward_only", "forward_only_")):
        v = [r for r in rows if r["variant"] == variant]
        out[f"{prefix}runs"] = len(v)
        out[f"{prefix}success_rate"] = round(float(np.mean([r["good"] for r in v])), 3)
        out[f"{prefix}false_success_rate"] = round(float(np.mean([r["false"] for r in v])), 3)
        out[f"{prefix}images_median"] = float(np.median([r["images"] for r in v]))
        for w in worlds:
            vw = [r["good"] for r in v if r["world"] == w]
            out[f"{w}_{prefix}success_rate"] = round(float(np.mean(vw)), 3) if vw else None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, metavar="OUT")
    ap.add_argument("--worlds", default=",".join(SHIPPED_WORLDS), help="comma-separated (default: every shipped)")
    ap.add_argument("--cameras", default="ideal,realistic")
    a = ap.parse_args(argv)
    worlds = [w for w in a.worlds.split(",") if w]
    profiles = [c for c in a.cameras.split(",") if c]
    bad = [w for w in worlds if w not in SHIPPED_WORLDS] + [c for c in profiles if c not in ("ideal", "realistic")]
    if bad:
        print(f"homing_near: unknown world or camera: {', '.join(bad)}")
        return 2
    ours = HomingConfig()
    variants = {"ours": ours, "forward_only": replace(ours, step_back_to_target_behind=False)}
    rows = [r for w in worlds for r in run_world(w, profiles, variants)]
    out = summarise(rows, worlds)
    for k, v in out.items():
        print(f"{k}: {v}")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({**out, "worlds": worlds, "cameras": profiles, "rows": rows}, indent=1))
    write_result("homing_near", command_line("homing_near", argv), {k: v for k, v in out.items() if v is not None},
                 headline(figure="homings from near the target that arrive (every shipped target, both cameras)",
                          unit="", ours=out["success_rate"], peer_name="forward step only",
                          peer=out["forward_only_success_rate"], target=">= forward step only"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
