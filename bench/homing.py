"""Closed-loop homing on the simulator (seed slide 10), with peers in the same run.

Runs from random starts where the target is recognisable: a straight free
path to the target (homing drives straight; routing is the planner's), 0.5-3 m from the
target pose, behind it within +-35 degrees of its view axis, heading up to
45 degrees off the target's, and the start image matches the target at
least at MAYBE level. Odometry noise is on (the world's model). Every start
is homed by
- ours: `frontend.homing.home` (planar relative pose, triplet distance,
  map-resection corrections);
- peer "open_loop": ours, stopped after the first triplet estimate (odometry
  alone from there: rotate, travel, rotate).

    python -m bench.homing --json OUT [--quick] [--camera ideal|realistic] [--runs N]

A run succeeds when `home` reports success AND the true final position is
within 0.08 m of the target pose (`reported_success_rate` is the first part
alone). With --camera realistic the mount tilt is first calibrated from in-place
turns (`frontend.calibration.calibrate_tilt`) and the front end uses the
calibrated camera; the per-pose floor jitter stays unknown.

JSON keys: success_rate, pos_err_m_median, pos_err_m_p95, yaw_err_deg_median,
steps_median, dist_rel_err_median (every triplet's remaining distance vs the
true camera-centre distance), residual_nees_median (the reported final residual, which the mission
records as a target pose coincidence, against the truth: 2.37 for an honest covariance) with
residual_xy_err_m_p68 / residual_xy_sigma_m_median, plus the same with the prefix open_loop_
and ratios (peer / ours).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result
from frontend.calibration import calibrate_tilt
from frontend.features import extract
from frontend.homing import HomingConfig, home
from frontend.target_match import MatchLevel, TargetMatcher
from service.mission.report import pose_to_frame, target_nees
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path
from visnav.se2 import wrap_angle


class TruthRecorder:
    """Driver wrapper that logs the true pose after every motion (evaluation only)."""

    def __init__(self, robot: SimRobot):
        self.robot = robot
        self.poses_after_move: list[tuple[float, float, float]] = []

    def capture(self):
        return self.robot.capture()

    def move(self, beta_rad, dist_m):
        rep = self.robot.move(beta_rad, dist_m)
        self.poses_after_move.append(self.robot.true_pose)
        return rep


def _starts(world, robot, tfeat, matcher, n, rng):
    out = []
    tries = 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        t = world.targets[len(out) % len(world.targets)]
        r = rng.uniform(0.5, 3.0)
        psi = rng.uniform(-math.radians(35), math.radians(35))
        x, y = t.x - r * math.cos(t.theta + psi), t.y - r * math.sin(t.theta + psi)
        th = wrap_angle(t.theta + rng.uniform(-math.radians(45), math.radians(45)))
        if not world.is_free(x, y):
            continue
        # homing drives straight at the target (slide 10); routing around walls is the planner's job
        d_goal = math.hypot(t.x - x, t.y - y)
        if robot.free_travel_m(x, y, math.atan2(t.y - y, t.x - x), d_goal) < d_goal - 1e-6:
            continue
        robot.teleport((x, y, th))
        fv = extract(robot.capture())
        m = matcher.score_one(fv, t.target_id)
        if m.level is MatchLevel.NO:
            continue
        out.append((t, (x, y, th), r))
    return out


def run_one(robot, cam, t, start, tf, cfg):
    robot.teleport(start)
    rec = TruthRecorder(robot)
    t0 = time.perf_counter()
    res = home(rec, cam, tf, cfg)
    wall = time.perf_counter() - t0
    x, y, th = robot.true_pose
    pos_err = math.hypot(x - t.x, y - t.y)
    yaw_err = abs(math.degrees(wrap_angle(th - t.theta)))
    o = cam.forward_offset_m
    tc = np.array([t.x + o * math.cos(t.theta), t.y + o * math.sin(t.theta)])
    dist_errs = []
    k = 0
    for step in res.records:
        if step.kind == "triplet" and step.triplet is not None and step.triplet.valid:
            pb = rec.poses_after_move[k]
            cb = np.array([pb[0] + o * math.cos(pb[2]), pb[1] + o * math.sin(pb[2])])
            true_d = float(np.linalg.norm(tc - cb))
            if true_d > 0.05:
                dist_errs.append(abs(step.triplet.dist_m - true_d) / true_d)
        k += len(step.commands)
    # the reported residual (the target pose in the final body frame, which the mission records as a pose
    # coincidence with this covariance) against the true one
    true_res = pose_to_frame((x, y, th), (t.x, t.y, t.theta))
    r_err, r_nees = [math.nan] * 3, math.nan
    rc = np.asarray(getattr(res, "residual_cov", np.full((3, 3), np.nan)), float)
    if res.success and np.all(np.isfinite(res.residual)) and np.all(np.isfinite(rc)):
        e = np.asarray(res.residual, float) - true_res
        r_err = [float(e[0]), float(e[1]), float(wrap_angle(e[2]))]
        r_nees = target_nees(res.residual, rc, true_res)
    return dict(success=bool(res.success and pos_err <= 0.08), reported_success=bool(res.success),
                reason=res.reason, pos_err_m=pos_err, yaw_err_deg=yaw_err, steps=res.steps,
                images=res.images_taken, dist_rel_errs=dist_errs, wall_s=wall,
                residual_err=r_err, residual_sigma=[float(math.sqrt(max(rc[i, i], 0.0))) if np.isfinite(rc[i, i])
                                                    else math.nan for i in range(3)], residual_nees=r_nees)


def summarise(rows):
    pe = np.array([r["pos_err_m"] for r in rows])
    ye = np.array([r["yaw_err_deg"] for r in rows])
    de = np.array([e for r in rows for e in r["dist_rel_errs"]])
    return {
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "reported_success_rate": float(np.mean([r["reported_success"] for r in rows])),
        "pos_err_m_median": float(np.median(pe)),
        "pos_err_m_p95": float(np.quantile(pe, 0.95)),
        "yaw_err_deg_median": float(np.median(ye)),
        "yaw_err_deg_p95": float(np.quantile(ye, 0.95)),
        "steps_median": float(np.median([r["steps"] for r in rows])),
        "images_median": float(np.median([r["images"] for r in rows])),
        "dist_rel_err_median": float(np.median(de)) if de.size else math.nan,
        "dist_rel_err_p90": float(np.quantile(de, 0.9)) if de.size else math.nan,
        "wall_s_median": float(np.median([r["wall_s"] for r in rows])),
        **residual_summary(rows),
    }


def residual_summary(rows) -> dict:
    """How honest the reported final residual is (what the mission records as a target pose coincidence):
    its 3-DOF NEES against the truth (median 2.37 when the covariance is right) and the error per axis."""
    nees = np.array([r.get("residual_nees", math.nan) for r in rows], float)
    err = np.array([r.get("residual_err", [math.nan] * 3) for r in rows], float)
    sig = np.array([r.get("residual_sigma", [math.nan] * 3) for r in rows], float)
    ok = np.isfinite(nees)
    if not ok.any():
        return {"residual_nees_median": math.nan}
    pos = np.hypot(err[ok, 0], err[ok, 1])
    return {"residual_nees_median": float(np.median(nees[ok])),
            "residual_pos_err_m_median": float(np.median(pos)), "residual_pos_err_m_p90": float(np.quantile(pos, 0.9)),
            "residual_xy_err_m_p68": float(np.quantile(np.abs(err[ok, :2]), 0.68)),
            "residual_yaw_err_deg_p68": float(np.degrees(np.quantile(np.abs(err[ok, 2]), 0.68))),
            "residual_xy_sigma_m_median": float(np.median(sig[ok, :2])),
            "residual_yaw_sigma_deg_median": float(np.degrees(np.median(sig[ok, 2])))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--camera", default="ideal", choices=["ideal", "realistic"])
    ap.add_argument("--runs", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world", default="room")
    ap.add_argument("--no-peers", action="store_true")
    a = ap.parse_args(argv)
    n = a.runs or (10 if a.quick else 40)
    world = load_world(shipped_world_path(a.world))
    robot = SimRobot(world, camera_profile=a.camera, seed=a.seed)
    # The robot ships without its mount tilt: homing runs after tilt calibration
    # (`frontend.calibration.calibrate_tilt`, in-place turns and short moves on a second robot
    # of the same world and seed); the per-pose floor jitter stays unknown.
    cam = robot.camera
    calib = {}
    if a.camera != "ideal":
        cal_robot = SimRobot(world, camera_profile=a.camera, seed=a.seed)
        cal = calibrate_tilt(cal_robot, cal_robot.camera)
        cam = cal.apply(robot.camera)
        true_cam = robot.profile.camera
        calib = {"tilt_calib_pitch_err_deg": math.degrees(cal.pitch_rad - true_cam.pitch_rad),
                 "tilt_calib_roll_err_deg": math.degrees(cal.roll_rad - true_cam.roll_rad)}
        print(f"tilt calibration: pitch error {calib['tilt_calib_pitch_err_deg']:.3f} deg, "
              f"roll error {calib['tilt_calib_roll_err_deg']:.3f} deg")
    tfeat = {tid: extract(img) for tid, img in robot.target_images().items()}
    matcher = TargetMatcher(tfeat, cam)
    rng = np.random.default_rng(a.seed)
    starts = _starts(world, robot, tfeat, matcher, n, rng)
    variants = {"ours": HomingConfig()}
    if not a.no_peers:
        variants["open_loop"] = HomingConfig(closed_loop=False, undershoot_m=0.0, undershoot_frac=0.0)
    rows = {k: [] for k in variants}
    for i, (t, start, r) in enumerate(starts):
        for name, cfg in variants.items():
            row = run_one(robot, cam, t, start, tfeat[t.target_id], cfg)
            row.update(target=t.target_id, start=start, start_dist_m=r)
            rows[name].append(row)
        o = rows["ours"][-1]
        print(f"run {i:2d} target {t.target_id} from {r:.2f} m: {'ok ' if o['success'] else 'FAIL'} "
              f"pos {100 * o['pos_err_m']:.1f} cm yaw {o['yaw_err_deg']:.2f} deg, {o['steps']} moves ({o['reason']})")
    out = {"world": a.world, "camera": a.camera, "runs": len(starts), **calib}
    out.update(summarise(rows["ours"]))
    for name in variants:
        if name == "ours":
            continue
        s = summarise(rows[name])
        out.update({f"{name}_{k}": v for k, v in s.items()})
        for k in ("pos_err_m_median", "pos_err_m_p95", "yaw_err_deg_median", "dist_rel_err_median"):
            out[f"ratio_{name}_over_ours_{k}"] = s[k] / out[k] if out[k] > 0 else math.nan
    out["failures"] = [{"target": r["target"], "start": r["start"], "reason": r["reason"],
                        "pos_err_m": r["pos_err_m"]} for r in rows["ours"] if not r["success"]]
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1))
    figures = {k: out[k] for k in ("runs", "success_rate", "pos_err_m_median", "pos_err_m_p95", "yaw_err_deg_median",
                                   "steps_median", "dist_rel_err_median") if k in out}
    figures.update({k: out[k] for k in ("residual_nees_median", "open_loop_success_rate", "open_loop_pos_err_m_median",
                                        "open_loop_pos_err_m_p95") if k in out})
    if "open_loop_pos_err_m_median" in out:
        write_result("homing", command_line("homing", argv), figures, headline(
            figure=f"final position error median ({a.camera} camera)", unit="cm", ours=100 * out["pos_err_m_median"],
            peer_name="open loop (first triplet estimate, then odometry)", peer=100 * out["open_loop_pos_err_m_median"],
            target="ours <= 3 cm"))
    print(f"\n{len(starts)} runs ({a.world}, {a.camera} camera, odometry noise on)")
    hdr = f"{'':10s} {'success':>8s} {'pos med cm':>10s} {'pos p95 cm':>10s} {'yaw med deg':>11s} " \
          f"{'moves':>6s} {'dist rel err':>12s}"
    print(hdr)
    for name in variants:
        s = summarise(rows[name])
        print(f"{name:10s} {s['success_rate']:8.3f} {100 * s['pos_err_m_median']:10.2f} "
              f"{100 * s['pos_err_m_p95']:10.2f} "
              f"{s['yaw_err_deg_median']:11.3f} {s['steps_median']:6.1f} {100 * s['dist_rel_err_median']:11.2f}%")
    o = out  # ours' keys are the unprefixed ones
    if math.isfinite(o.get("residual_nees_median", math.nan)):
        print(f"ours' reported final residual vs truth: NEES median {o['residual_nees_median']:.1f} (2.37 if honest); "
              f"position error median {100 * o['residual_pos_err_m_median']:.2f} cm, per-axis p68 "
              f"{100 * o['residual_xy_err_m_p68']:.2f} cm vs claimed sigma median "
              f"{100 * o['residual_xy_sigma_m_median']:.2f} cm; "
              f"yaw p68 {o['residual_yaw_err_deg_p68']:.3f} deg vs {o['residual_yaw_sigma_deg_median']:.3f} deg")
    for name in variants:
        if name != "ours":
            print(f"{name}/ours: pos median x{out[f'ratio_{name}_over_ours_pos_err_m_median']:.2f}, "
                  f"p95 x{out[f'ratio_{name}_over_ours_pos_err_m_p95']:.2f}, "
                  f"yaw x{out[f'ratio_{name}_over_ours_yaw_err_deg_median']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
