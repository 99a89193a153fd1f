"""Benchmark: planar relative pose (ours) against OpenCV and PoseLib on the same matches.

    python -m bench.relpose --json OUT [--quick] [--camera ideal|realistic] [--pairs N] [--mismatch-curve]
                            [--plane-curve] [--config JSON]
    python -m bench.relpose --json OUT --mission-log RUN.mcap [RUN.mcap ...] [--config JSON] [--compare JSON]
    python -m bench.relpose --json OUT --kitti DIR [--config JSON]

Views are rendered by the simulator (`service.sim`, world "room") at random
pose pairs with ground truth (distance 0.3-4 m, heading change up to 60 deg,
enough overlap); SIFT matches (`frontend.features`, best-first) get extra
random outliers at 0, 30 and 60 % (inserted at random places of the order, so
the quality order does not flag them). Every estimator sees the same rays:
ours directly, the peers as pixels of the level virtual camera (K applied to
the same undistorted, levelled rays). Errors are of the planar quantities the
product consumes: rotation error |dtheta - dtheta_true|, direction error
|bearing - bearing_true| (general estimates reduced with
`planar_essential.Rt_to_planar`); a failure (no estimate, invalid, None from
OpenCV) counts as 180 deg in the medians and percentiles. Times are per call
(median), estimators interleaved on each pair so machine load hits all alike.

Rows: `ours` is the product's answer (an "ambiguous" single-plane result
counts as a failure), given the matches' keypoint-size noise scales as the
product's callers give them (`features.Matches.noise_scale`; a synthetic
outlier gets the sizes of a random match); `ours_guess` takes the first
alternative of an ambiguous result (what a caller without odometry would pick;
same call, same time); `ours_unweighted` is `ours` without the noise scales
(the final refit unweighted).
`ours_minus_poselib_{dir,rot}_err_deg_ci95` (and `ours_guess_`, `realistic_`): the 95 % bootstrap
interval of the difference of medians, resampling pose pairs (2000 resamples), and `*_p_le_poselib`
the fraction of resamples where ours' median is not higher: with 200 pairs the medians of two
estimators near 0.2 deg are only known to a few hundredths of a degree.

CRLB: `*_crlb_ratio` = sqrt(median(e^T C^-1 e) / 1.386) (1.0 = efficient;
errors k times the bound give k) on synthetic matches with exactly Gaussian
0.5 px noise (the bound's assumptions hold); `*_crlb_ratio_rendered` is the
same on the rendered views, with C from the true inliers (Sampson error at the
true pose < 2 px) and their RMS noise: there the renderer/SIFT add systematic
errors no estimator removes.

With `--camera realistic` the same pose pairs are also rendered through the
realistic camera (3 deg pitch, 1 deg roll, 0.3 deg floor jitter, k1 = -0.25,
k2 = 0.08); the tilt is first calibrated with `frontend.calibration.calibrate_tilt`
on the simulated robot, and the realistic estimators use the calibrated camera.
`--mismatch-curve` measures the planar-mismatch statistics against a deliberate
tilt error (the curve behind `RelPoseConfig.mismatch_*`); `--plane-curve` the
single-plane decisions against the truth (the curves behind `RelPoseConfig.plane_*`).
`--config '{"field": value}'` overrides `RelPoseConfig` fields of `ours` (to measure a variant).

Mission views (`--mission-log`): the random pairs above rarely look like a mission's. A run log
(`visnav run ... --run-dir D` writes D/run.mcap) holds every capture with its true pose and the
target images; from it the bench forms the pairs homing feeds the estimator: each capture with
each target within `MISSION_MAX_DIST_M` and `MISSION_MAX_DTHETA_DEG` (capture -> target), and
consecutive captures (the triplet step), matched as homing does (1500 SIFT features, ratio 0.8),
no extra outliers. Pairs with at least `MIN_TRUE_INLIERS` true inliers are scored: medians (direction
only beyond `MISSION_MIN_BASELINE_M`), and the rate of wrong answers (`WRONG_DIR_DEG` /
`WRONG_ROT_DEG`, the direction again only beyond the baseline; no answer is wrong), for ours, the
`--compare` variant and PoseLib, by pair kind, and
the pairs where ours and the variant disagree (keys `mission_*`).
Real frames (`--kitti DIR`, `bench/relpose_kitti.py`): a KITTI odometry clip, ours (default
configuration) and PoseLib on the same SIFT matches over frame gaps 1, 2, 3, 5, 8, against the
clip's poses reduced to the planar quantities (keys `kitti_*`).
The compiled kernels are warmed up (compiled or loaded from numba's cache) before
anything is timed; `kernels_warm_up_s` says how long that took.

The estimators are in `bench/relpose_estimators.py`, the summaries in `bench/relpose_stats.py`, the
mission views in `bench/relpose_mission.py`.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from bench.relpose_estimators import (
    ESTIMATORS,
    MIN_TRUE_INLIERS,
    OURS_OVERRIDES,
    OUTLIER_RATES,
    TRUE_INLIER_PX,
    WRONG_DIR_DEG,
    WRONG_ROT_DEG,
    evaluate,
    poselib_camera,
    run_poselib,
    wrap_deg,
    wrong_mask,
)
from bench.relpose_mission import mission_log_pairs, run_mission_logs
from bench.relpose_stats import paired_median_diff_ci, paired_vs_poselib, print_paired, print_table, summarise
from bench.results import command_line, headline, write_result
from frontend import features
from frontend.calibration import calibrate_tilt
from frontend.camera import tilt_rotation
from frontend.geometry.crlb import efficiency_ratio, normalised_error_sq, planar_crlb
from frontend.geometry.planar_essential import normalise_rays, sampson_residuals
from frontend.geometry.relpose import RelPoseConfig, estimate_planar_relative_pose
from frontend.geometry.synthetic import true_planar_pose
from frontend.geometry.tilt import axis_from_tilt
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

__all__ = ["main", "mission_log_pairs", "paired_median_diff_ci", "paired_vs_poselib", "record_result",
           "run_mission_logs", "summarise"]


# ------------------------------------------------------------------ views
def random_pair(world, rng):
    for _ in range(10000):
        xa = rng.uniform(0.3, 7.7)
        ya = rng.uniform(0.3, 7.7)
        p = np.array([[xa, ya]])
        if not world.inside_rooms(p)[0] or world.distance_to_nearest(p)[0] < 0.35:
            continue
        tha = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(0.3, 4.0)
        phi = tha + rng.uniform(-math.radians(70), math.radians(70)) + (math.pi if rng.random() < 0.25 else 0.0)
        q = np.array([[xa + dist * math.cos(phi), ya + dist * math.sin(phi)]])
        if not world.inside_rooms(q)[0] or world.distance_to_nearest(q)[0] < 0.35:
            continue
        thb = tha + rng.uniform(-math.radians(60), math.radians(60))
        return (xa, ya, tha), (float(q[0, 0]), float(q[0, 1]), thb)
    raise RuntimeError("no pose pair found")


def matched_pixels(img_a, img_b):
    """Matched pixels of a and b and the matches' relative noise (`features.Matches.noise_scale`)."""
    fa, fb = features.extract(img_a), features.extract(img_b)
    m = features.match(fa, fb)
    return fa.keypoints_px[m.idx_a], fb.keypoints_px[m.idx_b], m.noise_scale(fa, fb)


def with_outliers(rng, px_a, px_b, scale, rate, w, h):
    n = px_a.shape[0]
    k = int(round(rate / (1.0 - rate) * n)) if rate > 0 else 0
    oa = rng.uniform([0, 0], [w - 1, h - 1], (k, 2))
    ob = rng.uniform([0, 0], [w - 1, h - 1], (k, 2))
    pa, pb = np.concatenate([px_a, oa]), np.concatenate([px_b, ob])
    # outliers inserted at random positions of the best-first order
    pos = np.concatenate([np.arange(n) + 0.5, rng.uniform(0, n, k)])
    o = np.argsort(pos, kind="stable")
    # an outlier's keypoint sizes are drawn from the inliers' (drawn last: the pixels stay the same stream)
    sc = np.concatenate([scale, rng.choice(scale, k)]) if k else scale
    return pa[o], pb[o], sc[o]


# ------------------------------------------------------------------ mismatch curve
def mismatch_curve(samples, f, rng, tilts_deg=(0.0, 0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 3.0)):
    """Planar fit vs the general fit when the rays are levelled with a wrong tilt of `delta` degrees.

    For each tilt error: the distribution of the mismatch statistic (sigma_planar / sigma_general)
    and the median direction and rotation errors of the planar and of the general estimate, and of
    the rule "general when the ratio exceeds t" for a few t.
    """
    rows = []
    thresholds = (1.05, 1.1, 1.2, 1.5, 2.0)
    for delta in tilts_deg:
        llr, e_pl, e_ge, r_pl, r_ge = [], [], [], [], []
        for ra, rb, (bt, dt) in samples:
            phi = rng.uniform(0, 2 * math.pi)
            Rerr = tilt_rotation(math.radians(delta) * math.cos(phi), math.radians(delta) * math.sin(phi))
            ra2, rb2 = ra @ Rerr.T, rb @ Rerr.T
            ok = (ra2[:, 2] > 1e-6) & (rb2[:, 2] > 1e-6)
            ra2, rb2 = ra2[ok], rb2[ok]
            rp = estimate_planar_relative_pose(
                ra2, rb2, config=RelPoseConfig(focal_px=f, mismatch_sigma_ratio=math.inf))
            rg = estimate_planar_relative_pose(
                ra2, rb2, config=RelPoseConfig(focal_px=f, mismatch_sigma_ratio=-math.inf))
            if not (rp.valid and rp.bearing_valid and rg.valid and rg.bearing_valid):
                continue
            q = rp.diagnostics.get("mismatch_sigma_ratio", math.nan)
            if not math.isfinite(q):
                continue
            llr.append(q)
            e_pl.append(wrap_deg(rp.bearing_rad - bt))
            e_ge.append(wrap_deg(rg.bearing_rad - bt))
            r_pl.append(wrap_deg(rp.dtheta_rad - dt))
            r_ge.append(wrap_deg(rg.dtheta_rad - dt))
        llr, e_pl, e_ge = np.array(llr), np.array(e_pl), np.array(e_ge)
        row = {"tilt_err_deg": delta, "n": int(llr.size),
               "sigma_ratio_p10": float(np.percentile(llr, 10)), "sigma_ratio_median": float(np.median(llr)),
               "sigma_ratio_p90": float(np.percentile(llr, 90)),
               "planar_dir_err_deg": float(np.median(e_pl)), "general_dir_err_deg": float(np.median(e_ge)),
               "planar_rot_err_deg": float(np.median(r_pl)), "general_rot_err_deg": float(np.median(r_ge))}
        for th in thresholds:
            sel = np.where(llr > th, e_ge, e_pl)
            row[f"rule_dir_err_deg_at_{th:g}"] = float(np.median(sel))
            row[f"general_rate_at_{th:g}"] = float(np.mean(llr > th))
        rows.append(row)
    return rows


# ------------------------------------------------------------------ single-plane decision curve
PLANE_RIGHT_DEG = 2.0


def plane_curve(records):
    """Decision curves of the single-plane test (the curves behind `RelPoseConfig.plane_*`).

    records: (plane events of one `ours` call, truth). Only events where exactly one of the two
    planar solutions is right (bearing and dtheta within PLANE_RIGHT_DEG) count. For the sign test
    on the off-plane counts, |only2 - only1| >= z sqrt(only1 + only2) + c, and for the 5-DOF cost
    test, |llr| > T (on the events the sign test left undecided, where it is computed): the fraction
    of events decided and the number decided wrongly.
    """
    ev = []
    for events, (bt, dt) in records:
        for e in events:
            if e.get("decision") == "slide":
                continue  # no test decided it (the refinement slid back): not a point of these curves
            ok = [max(wrap_deg(b - bt), wrap_deg(d - dt)) < PLANE_RIGHT_DEG for b, d in (e["pose1"], e["pose2"])]
            if ok[0] != ok[1]:
                ev.append((1 if ok[1] else -1, e["only2"] - e["only1"], e["only1"] + e["only2"], e["llr"]))
    out = {"events": len(ev), "sign": [], "cost": []}
    if not ev:
        return out
    a = np.array(ev, dtype=float)
    y, dif, tot, llr = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    for z in (1.0, 1.5, 2.0, 3.0):
        for c in (0.0, 1.0, 2.0):
            dec = (np.abs(dif) >= z * np.sqrt(tot) + c) & (dif != 0)
            out["sign"].append({"z": z, "c": c, "decided": float(dec.mean()),
                                "wrong": int(np.sum(dec & (np.sign(dif) != y)))})
    fin = np.isfinite(llr)
    for t in (20.0, 40.0, 100.0, 200.0):
        dec = fin & (np.abs(llr) > t)
        out["cost"].append({"llr": t, "events": int(fin.sum()),
                            "decided": float(np.mean(dec[fin])) if fin.any() else math.nan,
                            "wrong": int(np.sum(dec & (np.sign(llr) != y)))})
    return out


# ------------------------------------------------------------------ synthetic CRLB check
def synthetic_crlb(n_pairs, rng, noise_px=0.5):
    """Efficiency on synthetic matches with exactly Gaussian pixel noise (where the bound is the bound).

    Random non-coplanar points in front of pose a, the bench's pose-pair distribution (distance
    0.3-4 m, heading change up to 60 deg), ideal camera, no outliers.
    """
    from frontend.camera import PinholeCamera
    from frontend.geometry.synthetic import random_pose_pair, two_views

    cam = PinholeCamera()
    d2 = {"ours": [], "ours_3pt": [], "poselib": []}
    K = cam.K
    pcam = poselib_camera(K)
    done = 0
    while done < n_pairs:
        wTa, wTb = random_pose_pair(rng, (0.3, 4.0), math.radians(60))
        ra, rb, pa, pb, truth = two_views(rng, cam, wTa, wTb, n=300, noise_px=noise_px)
        if ra.shape[0] < 30:
            continue
        done += 1
        C = planar_crlb(truth[0], truth[1], ra, rb, noise_px, cam.fx_px)
        for name, solver in (("ours", "2pt"), ("ours_3pt", "3pt")):
            r = estimate_planar_relative_pose(ra, rb, config=RelPoseConfig(solver=solver, focal_px=cam.fx_px))
            if r.valid and r.bearing_valid:
                d2[name].append(normalised_error_sq(np.array([r.bearing_rad - truth[0], r.dtheta_rad - truth[1]]), C))
        out = run_poselib(pa, pb, pcam, {})
        if out is not None:
            d2["poselib"].append(normalised_error_sq(np.array([out[0] - truth[0], out[1] - truth[1]]), C))
    return {k: efficiency_ratio(np.array(v)) for k, v in d2.items()}


# ------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", required=True, help="output JSON path")
    ap.add_argument("--quick", action="store_true", help="30 pose pairs instead of 200")
    ap.add_argument("--camera", choices=("ideal", "realistic"), default="ideal")
    ap.add_argument("--pairs", type=int, default=None)
    ap.add_argument("--world", default="room")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mismatch-curve", action="store_true")
    ap.add_argument("--plane-curve", action="store_true",
                    help="print the single-plane decision curves (sign test, 5-DOF cost test) against the truth")
    ap.add_argument("--config", default="{}", help="JSON object of RelPoseConfig overrides for ours")
    ap.add_argument("--mission-log", nargs="+", default=None, help="score mission views of these run logs instead")
    ap.add_argument("--kitti", default=None, metavar="DIR", help="score a KITTI clip (bench/relpose_kitti.py) instead")
    ap.add_argument("--compare", default=None, help="with --mission-log: JSON RelPoseConfig overrides of a variant")
    args = ap.parse_args(argv)
    OURS_OVERRIDES.update(json.loads(args.config))
    # compile (or load from numba's cache) the compiled kernels before anything is timed
    from frontend.geometry import kernels
    t0 = time.perf_counter()
    kernels.warm_up()
    warm_s = time.perf_counter() - t0
    print(f"kernels ready in {warm_s:.2f} s (compile on the first run of a checkout, then numba's cache)")
    if args.kitti:
        return _kitti_main(args.kitti, args.json, argv)
    if args.mission_log:
        rc = run_mission_logs(args.mission_log, None if args.compare is None else json.loads(args.compare), args.json)
        if args.compare is None:
            _record_mission(json.loads(Path(args.json).read_text()), argv)
        return rc
    n_pairs = args.pairs or (30 if args.quick else 200)
    world = load_world(shipped_world_path(args.world))
    rng = np.random.default_rng(args.seed)
    robots = {"ideal": SimRobot(world, "ideal", seed=args.seed)}
    cams = {"ideal": robots["ideal"].camera}
    summary: dict = {"pairs": n_pairs, "world": args.world, "camera": args.camera, "kernels_warm_up_s": warm_s,
                     "ours_config": dict(OURS_OVERRIDES)}
    if args.camera == "realistic":
        robots["realistic"] = SimRobot(world, "realistic", seed=args.seed)
        rob = robots["realistic"]
        t0 = time.perf_counter()
        cal = calibrate_tilt(rob, rob.camera)
        true_cam = rob.profile.camera
        a_true = axis_from_tilt(true_cam.pitch_rad, true_cam.roll_rad)
        summary["tilt_calib_err_deg"] = math.degrees(math.acos(min(1.0, abs(float(a_true @ cal.axis_c)))))
        summary["tilt_calib_pitch_err_deg"] = math.degrees(cal.pitch_rad - true_cam.pitch_rad)
        summary["tilt_calib_roll_err_deg"] = math.degrees(cal.roll_rad - true_cam.roll_rad)
        summary["tilt_calib_s"] = time.perf_counter() - t0
        summary["floor_tilt_deg"] = math.degrees(cal.floor_tilt_rad)
        summary["realistic_planar_motion"] = cal.planar_motion
        cams["realistic"] = cal.apply(rob.camera)
        print(f"tilt calibration: pitch {math.degrees(cal.pitch_rad):.3f} deg "
              f"(true {math.degrees(true_cam.pitch_rad):.3f}), "
              f"roll {math.degrees(cal.roll_rad):.3f} deg (true {math.degrees(true_cam.roll_rad):.3f}); "
              f"axis error {summary['tilt_calib_err_deg']:.3f} deg, {cal.num_rotations} rotations, "
              f"{cal.num_translations} moves, {summary['tilt_calib_s']:.1f} s; floor tilt over the moves "
              f"{summary['floor_tilt_deg']:.3f} deg: {'planar model' if cal.planar_motion else 'general estimates'}")
    timings, errors, crlb_d2, extra, rates = {}, {}, {}, {}, []
    curve_samples = []
    done = 0
    t_start = time.perf_counter()
    while done < n_pairs:
        wTa, wTb = random_pair(world, rng)
        truth = true_planar_pose(cams["ideal"], wTa, wTb)
        per_cam = {}
        ok = True
        for cname, rob in robots.items():
            cam = cams[cname]
            img_a, img_b = rob.render_at(wTa), rob.render_at(wTb)
            px_a, px_b, scale = matched_pixels(img_a, img_b)
            if px_a.shape[0] < MIN_TRUE_INLIERS:
                ok = False
                break
            ra, rb = cam.pixels_to_ideal_rays(px_a), cam.pixels_to_ideal_rays(px_b)
            rt = sampson_residuals(np.array([truth]), normalise_rays(ra), normalise_rays(rb))[0] * cam.fx_px
            if np.count_nonzero(np.abs(rt) < TRUE_INLIER_PX) < MIN_TRUE_INLIERS:
                ok = False
                break
            per_cam[cname] = (px_a, px_b, scale)
        if not ok:
            continue
        done += 1
        for rate in OUTLIER_RATES:
            seed_o = int(rng.integers(1 << 31))
            rates.append(rate)
            for cname in robots:
                cam = cams[cname]
                px_a, px_b, scale = with_outliers(np.random.default_rng(seed_o), *per_cam[cname], rate,
                                                  cam.width_px, cam.height_px)
                ra, rb = cam.pixels_to_ideal_rays(px_a), cam.pixels_to_ideal_rays(px_b)
                tag = "" if cname == "ideal" else "realistic_"
                evaluate(ra, rb, scale, cam.ideal().K, cam.fx_px, truth, timings, errors, crlb_d2, extra, tag,
                         planar_motion=cam.planar_motion)
                if args.mismatch_curve and cname == "ideal" and len(curve_samples) < 150:
                    curve_samples.append((ra, rb, truth))
        if done % 20 == 0:
            print(f"  {done}/{n_pairs} pairs, {time.perf_counter() - t_start:.0f} s", flush=True)
    summary.update(summarise(timings, errors, crlb_d2, rates))
    summary.update(paired_vs_poselib(errors))
    # on rendered views the bound is from the measured noise; the renderer and SIFT add systematic
    # errors no estimator removes, so the efficiency figure of record is the synthetic one
    for name in ESTIMATORS:
        summary[name + "_crlb_ratio_rendered"] = summary.pop(name + "_crlb_ratio")
    syn = synthetic_crlb(30 if args.quick else 100, np.random.default_rng(args.seed + 7))
    for name, v in syn.items():
        summary[name + "_crlb_ratio"] = v
    print(f"synthetic Gaussian noise (0.5 px): ours / CRLB {syn['ours']:.3f}, ours_3pt / CRLB {syn['ours_3pt']:.3f}, "
          f"poselib / CRLB {syn['poselib']:.3f} (target ours <= 1.3)")
    summary["evaluations"] = len(rates)
    summary["noise_px_median"] = float(np.nanmedian(extra["noise_px"]))
    summary["crlb_rot_deg_median"] = float(np.nanmedian(extra["crlb_rot_deg"]))
    summary["crlb_dir_deg_median"] = float(np.nanmedian(extra["crlb_dir_deg"]))
    summary["ours_general_rate"] = float(np.mean(extra.get("ours_general", [0])))
    summary["ours_ms_over_opencv_magsac"] = summary["ours_ms"] / summary["opencv_magsac_ms"]
    summary["ours_ms_over_poselib"] = summary["ours_ms"] / summary["poselib_ms"]
    summary["ours_cpu_over_opencv_magsac"] = summary["ours_cpu_ms"] / summary["opencv_magsac_cpu_ms"]
    summary["ours_cpu_over_poselib"] = summary["ours_cpu_ms"] / summary["poselib_cpu_ms"]
    summary["exceptions"] = extra.get("exceptions", [])[:10]
    for tg in ("", "realistic_"):
        for nm in ("ours", "ours_guess", "poselib"):
            if errors.get(tg + nm):
                e = np.abs(np.asarray(errors[tg + nm], float))
                summary[tg + nm + "_wrong_rate"] = float(np.mean(wrong_mask(e)))
        if extra.get(tg + "ours_overconfident"):
            summary[tg + "ours_overconfident_rate"] = float(np.mean(extra[tg + "ours_overconfident"]))
        if tg + "ours_wrong_rate" in summary:
            print(f"{tg or 'ideal_'}wrong (dir > {WRONG_DIR_DEG:g} deg or rot > {WRONG_ROT_DEG:g} deg or none): ours "
                  f"{summary[tg + 'ours_wrong_rate']:.3f}, guess {summary.get(tg + 'ours_guess_wrong_rate', 0):.3f}, "
                  f"PoseLib {summary.get(tg + 'poselib_wrong_rate', 0):.3f}; ours overconfident (> 5 own sigmas) "
                  f"{summary.get(tg + 'ours_overconfident_rate', float('nan')):.3f}")
    from collections import Counter
    for tg in ("", "realistic_"):
        for nm in ("ours", "ours_3pt"):
            if tg + nm + "_reasons" in extra:
                summary[tg + nm + "_reasons"] = dict(Counter(extra[tg + nm + "_reasons"]))
    print_table(summary, "", f"ideal camera: {n_pairs} pose pairs x {len(OUTLIER_RATES)} outlier rates "
                             f"(noise {summary['noise_px_median']:.2f} px; "
                             f"CRLB rot {summary['crlb_rot_deg_median']:.3f} deg, "
                             f"dir {summary['crlb_dir_deg_median']:.3f} deg)")
    print_paired(summary, "")
    if "realistic" in robots:
        rs = summarise(timings, errors, crlb_d2, rates, "realistic_")
        summary.update(rs)
        summary.update(paired_vs_poselib(errors, "realistic_"))
        summary["realistic_ours_general_rate"] = float(np.mean(extra.get("realistic_ours_general", [0])))
        summary["realistic_ours_over_ideal_rot"] = summary["realistic_ours_rot_err_deg"] / summary["ours_rot_err_deg"]
        summary["realistic_ours_over_ideal_dir"] = summary["realistic_ours_dir_err_deg"] / summary["ours_dir_err_deg"]
        summary["realistic_ours_ms_over_poselib"] = summary["realistic_ours_ms"] / summary["realistic_poselib_ms"]
        print_table(summary, "realistic_", "realistic camera (calibrated tilt):")
        print_paired(summary, "realistic_")
        print(f"realistic/ideal ours: rot {summary['realistic_ours_over_ideal_rot']:.2f}x, dir "
              f"{summary['realistic_ours_over_ideal_dir']:.2f}x; general model used in "
              f"{100 * summary['realistic_ours_general_rate']:.1f} % of pairs")
    print(f"\nours / opencv_magsac time: {summary['ours_ms_over_opencv_magsac']:.3f} (target <= 0.25); "
          f"ours / poselib time: {summary['ours_ms_over_poselib']:.3f} (target <= 0.1); CPU time ratios "
          f"{summary['ours_cpu_over_opencv_magsac']:.3f} and {summary['ours_cpu_over_poselib']:.3f}")
    if args.plane_curve:
        pc = plane_curve(extra.get("plane_events", []))
        summary["plane_curve"] = pc
        print(f"\nsingle-plane decisions with exactly one right solution: {pc['events']} "
              f"(RelPoseConfig: sign z 2, c 1; cost 40)")
        for row in pc["sign"]:
            print(f"  sign test z {row['z']:.1f} c {row['c']:.0f}: decided {row['decided']:.2f}, wrong {row['wrong']}")
        for row in pc["cost"]:
            print(f"  cost test |llr| > {row['llr']:5.0f} ({row['events']} undecided by the sign test): "
                  f"decided {row['decided']:.2f}, wrong {row['wrong']}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(summary, indent=2, default=float))
    if args.mismatch_curve:
        curve = mismatch_curve(curve_samples, cams["ideal"].fx_px, np.random.default_rng(args.seed + 1))
        summary["mismatch_curve"] = curve
        print("\nmismatch curve (rays levelled with a wrong tilt; q = sigma_planar / sigma_general):")
        ths = (1.05, 1.1, 1.2, 1.5, 2.0)
        print(f"{'tilt':>5s} {'n':>4s} {'q p10/med/p90':>20s} {'dir planar':>10s} {'general':>8s} "
              f"{'rot planar':>10s} {'general':>8s}  " + " ".join(f"rule@{t:<5g}" for t in ths))
        for row in curve:
            print(f"{row['tilt_err_deg']:5.2f} {row['n']:4d} "
                  f"{row['sigma_ratio_p10']:6.3f}/{row['sigma_ratio_median']:6.3f}/"
                  f"{row['sigma_ratio_p90']:6.3f} {row['planar_dir_err_deg']:10.3f} {row['general_dir_err_deg']:8.3f} "
                  f"{row['planar_rot_err_deg']:10.3f} {row['general_rot_err_deg']:8.3f}  "
                  + " ".join(f"{row[f'rule_dir_err_deg_at_{t:g}']:5.2f}/{row[f'general_rate_at_{t:g}']:.2f}"
                             for t in ths))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(summary, indent=2, default=float))
    print(f"wrote {args.json}")
    record_result(summary, argv)
    return 0


def _kitti_main(directory: str, json_path: str, argv) -> int:
    import sys

    from bench.relpose_kitti import KittiError, print_kitti, run_kitti

    try:
        summary = run_kitti(directory)
    except KittiError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary["ours_config"] = dict(OURS_OVERRIDES)
    print_kitti(summary)
    Path(json_path).parent.mkdir(parents=True, exist_ok=True)
    Path(json_path).write_text(json.dumps(summary, indent=2, default=float))
    print(f"wrote {json_path}")
    keys = ["kitti_pairs", "kitti_ours_rot_err_deg", "kitti_ours_dir_err_deg", "kitti_poselib_rot_err_deg",
            "kitti_poselib_dir_err_deg", "kitti_ours_ms", "kitti_poselib_ms", "kitti_ours_fail",
            "kitti_ours_wrong_rate", "kitti_poselib_wrong_rate", "kitti_ours_general_rate"]
    write_result("relpose_kitti", command_line("relpose", argv), {k: summary[k] for k in keys}, headline(
        figure="time per call (KITTI real frames)", unit="ms", ours=summary["kitti_ours_ms"], peer_name="PoseLib",
        peer=summary["kitti_poselib_ms"], target="<= 0.25"))
    return 0


def _record_mission(summary: dict, argv) -> None:
    """The envelope of a mission-view run (bench/results/relpose_mission.json)."""
    keys = ["mission_pairs", "mission_ours_wrong_rate", "mission_poselib_wrong_rate", "turns_ours_wrong_rate",
            "turns_poselib_wrong_rate", "mission_ours_overconfident_rate", "mission_ours_rot_err_deg",
            "mission_poselib_rot_err_deg", "mission_ours_dir_err_deg", "mission_poselib_dir_err_deg",
            "mission_ours_ms", "mission_poselib_ms"]
    write_result("relpose_mission", command_line("relpose", argv), {k: summary[k] for k in keys if k in summary},
                 headline(figure="wrong relative poses on mission views", unit="",
                          ours=summary["mission_ours_wrong_rate"], peer_name="PoseLib",
                          peer=summary["mission_poselib_wrong_rate"], target="<= 1"))


def record_result(summary: dict, argv) -> None:
    """The envelope of a pose-pair run (bench/results/relpose.json)."""
    keys = ["pairs", "ours_rot_err_deg", "ours_dir_err_deg", "poselib_rot_err_deg", "poselib_dir_err_deg",
            "ours_ms", "opencv_magsac_ms", "poselib_ms", "ours_ms_over_opencv_magsac", "ours_ms_over_poselib",
            "ours_crlb_ratio", "realistic_ours_rot_err_deg", "realistic_ours_dir_err_deg",
            "realistic_poselib_rot_err_deg", "realistic_poselib_dir_err_deg", "realistic_ours_ms_over_poselib",
            "ours_guess_dir_err_deg", "ours_wrong_rate", "ours_guess_wrong_rate", "poselib_wrong_rate",
            "ours_overconfident_rate", "realistic_ours_wrong_rate", "realistic_poselib_wrong_rate",
            "realistic_ours_overconfident_rate"]
    figures = {k: summary[k] for k in keys if k in summary}
    write_result("relpose", command_line("relpose", argv), figures, headline(
        figure="time per call (ideal camera)", unit="ms", ours=summary["ours_ms"], peer_name="PoseLib",
        peer=summary["poselib_ms"], target="<= 0.1"))


if __name__ == "__main__":
    raise SystemExit(main())
