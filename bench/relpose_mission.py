"""Mission views for the relpose bench (`--mission-log`): the pairs homing feeds the estimator, formed
from run logs with their true poses, scored for ours, a variant and PoseLib (see `bench/relpose.py`).

Pair kinds: `target` (a capture against a target image), `consecutive` (two consecutive captures) and,
among the consecutive ones, `turns`: the in-place turns at a stop (the robot's centre moved less than
`MISSION_MIN_BASELINE_M`; only the camera's mount offset gives parallax, so only the rotation is scored).
`mission_{ours,variant}_overconfident_rate`: valid answers off by more than `OVERCONFIDENT_SIGMAS` of
their own claimed sigmas (rotation, or direction when the answer has one).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from bench.relpose_estimators import (
    FAIL_DEG,
    MIN_TRUE_INLIERS,
    OURS_OVERRIDES,
    OVERCONFIDENT_SIGMAS,
    TRUE_INLIER_PX,
    WRONG_DIR_DEG,
    WRONG_ROT_DEG,
    overconfident,
    poselib_camera,
    run_ours,
    run_poselib,
    virtual_px,
    wrap_deg,
    wrong_mask,
)
from frontend import features
from frontend.geometry.planar_essential import normalise_rays, sampson_residuals
from frontend.geometry.synthetic import true_planar_pose
from service.sim.world import load_world, shipped_world_path

MISSION_MAX_DIST_M = 4.0
MISSION_MAX_DTHETA_DEG = 75.0
MISSION_MIN_BASELINE_M = 0.1


def mission_log_pairs(path: str) -> list[dict]:
    """(capture -> target) and (capture k-1 -> capture k) pairs of a run log, with the true relative pose."""
    from service.mcap_log import read_log

    contents = read_log(path)
    cfg = json.loads(contents.metadata.get("visnav", {}).get("config", "{}"))
    sim = cfg.get("sim", {})
    world = load_world(shipped_world_path(sim.get("world", "room")))
    cam, levelled, caps, targets, truth = None, None, [], {}, {}
    for topic, m in contents.messages():
        if topic.endswith("camera/info"):
            cam = m.to_camera()
        elif topic.endswith("camera/levelled"):
            levelled = m.to_camera()
        elif topic.endswith("camera/capture"):
            caps.append(m)
        elif topic.endswith("targets/image"):
            targets[m.target_id] = m.to_array()
        elif topic.endswith("truth/pose"):
            truth[m.pose_index] = np.array([m.x_m, m.y_m, m.theta_rad])
    if cam is None:
        raise SystemExit(f"{path}: no camera/info message: not a visnav run log")
    cam = levelled if levelled is not None else cam
    target_pose = {int(t[0]): np.array(t[1:4], dtype=float) for t in world.targets}
    feat_t = {k: features.extract(v, 1500) for k, v in targets.items()}
    out: list[dict] = []

    def add(fa, fb, wTa, wTb, kind):
        m = features.match(fa, fb, ratio=0.8)
        if len(m) < 8:
            return
        pa, pb = m.points(fa, fb)
        ra, rb = cam.pixels_to_ideal_rays(pa), cam.pixels_to_ideal_rays(pb)
        tr = true_planar_pose(cam, wTa, wTb)
        rt = sampson_residuals(np.array([tr]), normalise_rays(ra), normalise_rays(rb))[0] * cam.fx_px
        if np.count_nonzero(np.abs(rt) < TRUE_INLIER_PX) < MIN_TRUE_INLIERS:
            return
        out.append(dict(kind=kind, ra=ra, rb=rb, scale=m.noise_scale(fa, fb), truth=tr, f=cam.fx_px, K=cam.ideal().K,
                        baseline_m=float(np.hypot(*(wTb[:2] - wTa[:2]))), camera=sim.get("camera", "?"),
                        planar_motion=cam.planar_motion))

    prev = None
    for msg in caps:
        wTa = truth.get(msg.pose_index)
        if wTa is None:
            continue
        fa = features.extract(msg.to_array(), 1500)
        for tid, wTt in target_pose.items():
            if tid in feat_t and (np.hypot(*(wTt[:2] - wTa[:2])) <= MISSION_MAX_DIST_M
                                  and wrap_deg(wTt[2] - wTa[2]) <= MISSION_MAX_DTHETA_DEG):
                add(fa, feat_t[tid], wTa, wTt, "target")
        if prev is not None and prev[0] != msg.pose_index:
            add(prev[2], fa, prev[1], wTa, "consecutive")
        prev = (msg.pose_index, wTa, fa)
    return out


def run_mission_logs(paths: list[str], compare: dict | None, json_path: str) -> int:
    pairs = [p for path in paths for p in mission_log_pairs(path)]
    if not pairs:
        raise SystemExit(f"no scorable pairs in {paths}")
    names = ["ours"] + (["variant"] if compare is not None else []) + ["poselib"]
    err = {n: [] for n in names}
    ms = {n: [] for n in names}
    general = {n: [] for n in names[:-1]}
    overconf = {n: [] for n in names[:-1]}  # per pair: True / False for a valid answer, None otherwise
    for p in pairs:
        bt, dt = p["truth"]
        K = p["K"]
        cam = poselib_camera(K)
        for n in names:
            t0 = time.perf_counter()
            r = None
            if n == "poselib":
                o = run_poselib(virtual_px(p["ra"], K), virtual_px(p["rb"], K), cam, {})
                b, d = (math.nan, math.nan) if o is None else o[:2]
            else:
                b, d, r = run_ours(p["ra"], p["rb"], p["f"], "2pt", OURS_OVERRIDES if n == "ours" else compare,
                                   scale=p["scale"], planar_motion=p["planar_motion"])
                general[n].append(r.model == "general")
            ms[n].append((time.perf_counter() - t0) * 1e3)
            e = (wrap_deg(b - bt) if math.isfinite(b) else FAIL_DEG,
                 wrap_deg(d - dt) if math.isfinite(d) else FAIL_DEG)
            err[n].append(e)
            if r is not None:
                overconf[n].append(overconfident(r, *e) if r.valid else None)
    kinds = np.array([p["kind"] for p in pairs])
    base = np.array([p["baseline_m"] for p in pairs])

    turn = (kinds == "consecutive") & (base <= MISSION_MIN_BASELINE_M)

    def wrong_of(e):
        return wrong_mask(e, direction_scored=base > MISSION_MIN_BASELINE_M)

    summary: dict = {"mission_logs": paths, "mission_pairs": len(pairs), "mission_ours_config": dict(OURS_OVERRIDES),
                     "mission_variant_config": compare}
    print(f"{len(pairs)} mission pairs from {len(paths)} log(s) (target {int((kinds == 'target').sum())}, "
          f"consecutive {int((kinds == 'consecutive').sum())}, of them in-place turns {int(turn.sum())}); "
          f"wrong = dir > {WRONG_DIR_DEG:g} deg "
          f"(baseline > {MISSION_MIN_BASELINE_M:g} m) or rot > {WRONG_ROT_DEG:g} deg or no answer")
    print(f"{'estimator':10s} {'kind':12s} {'n':>5s} {'dir med':>8s} {'rot med':>8s} {'wrong':>6s} {'ms':>7s} "
          f"{'general':>8s}")
    for n in names:
        e = np.array(err[n])
        wrong = wrong_of(e)
        for kind in ("all", "target", "consecutive", "turns"):
            sel = {"all": np.ones(len(pairs), bool), "turns": turn}.get(kind, kinds == kind)
            if not sel.any():
                continue
            key = {"all": f"mission_{n}", "turns": f"turns_{n}"}.get(kind, f"mission_{n}_{kind}")
            far = sel & (base > MISSION_MIN_BASELINE_M)  # a turn in place has no direction to score
            summary[key + "_dir_err_deg"] = float(np.median(e[far, 0])) if far.any() else math.nan
            summary[key + "_rot_err_deg"] = float(np.median(e[sel, 1]))
            summary[key + "_wrong_rate"] = float(np.mean(wrong[sel]))
            g = float(np.mean(np.array(general[n])[sel])) if n in general else math.nan
            if n in general:
                summary[key + "_general_rate"] = g
            print(f"{n:10s} {kind:12s} {int(sel.sum()):5d} {summary[key + '_dir_err_deg']:8.3f} "
                  f"{summary[key + '_rot_err_deg']:8.3f} {summary[key + '_wrong_rate']:6.3f} "
                  f"{np.median(np.array(ms[n])[sel]):7.2f} {g:8.2f}")
        summary[f"mission_{n}_ms"] = float(np.median(ms[n]))
        if n in overconf:
            oc = [v for v in overconf[n] if v is not None]
            summary[f"mission_{n}_valid"] = len(oc)
            summary[f"mission_{n}_overconfident_rate"] = float(np.mean(oc)) if oc else math.nan
    for n in names:
        oc = (f", overconfident (> {OVERCONFIDENT_SIGMAS:g} own sigmas) "
              f"{summary[f'mission_{n}_overconfident_rate']:.3f} of {summary[f'mission_{n}_valid']} valid answers"
              if n in overconf else "")
        print(f"{n}: wrong {summary[f'mission_{n}_wrong_rate']:.3f} "
              f"(turns {summary.get(f'turns_{n}_wrong_rate', math.nan):.3f}){oc}")
    if compare is not None:
        a, v = wrong_of(np.array(err["ours"])), wrong_of(np.array(err["variant"]))
        summary["mission_only_ours_wrong"] = int(np.count_nonzero(a & ~v))
        summary["mission_only_variant_wrong"] = int(np.count_nonzero(v & ~a))
        print(f"wrong for ours only: {summary['mission_only_ours_wrong']}, for the variant only: "
              f"{summary['mission_only_variant_wrong']}")
    Path(json_path).parent.mkdir(parents=True, exist_ok=True)
    Path(json_path).write_text(json.dumps(summary, indent=2, default=float))
    print(f"wrote {json_path}")
    return 0
