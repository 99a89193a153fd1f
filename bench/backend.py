"""Back-end benchmark: iSAM2 vs batch LM vs the thesis' EKF, consistency, latency, w10000.

    python -m bench.backend --json OUT [--quick]

1. Accuracy on simulated missions (factors/simulate.py: excursions from the
   reference, homing onto targets, returns, graph building; odometry noise as
   the simulator's), identical measurements for every estimator. Target pose
   error relative to the reference, RMSE in m and deg, over seeds.
2. NEES of the iSAM2 target poses (3-dof) with the two-sided 95 % chi-square
   band for the number of samples.
3. iSAM2 latency: odometry with a return to the reference every 100 poses;
   per-update and marginal-query times around 1k, 5k, 10k poses.
4. gtsam's Data/w10000.graph one pose at a time through our Estimator vs a
   plain ISAM2 loop over the same factors (same params, same run), and batch
   LM's final error.
Peers are measured in the same run; medians and ratios are printed.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import gtsam
import numpy as np
from scipy.stats import chi2

from bench.results import command_line, headline, write_result
from factors.batch import BatchSolution
from factors.ekf import EkfConfig, RevisitMode, ThesisEKF
from factors.estimator import Estimator, EstimatorConfig
from factors.factor_builder import FactorConfig, RobustKind
from factors.measurements import REFERENCE, OdometryStep, PoseCoincidence, robot
from factors.odometry import wrap_angle
from factors.simulate import MissionSimConfig, simulate_mission


# ------------------------------------------------------------------ 1 + 2
def target_errors(solver, sim) -> tuple[list[np.ndarray], list[float]]:
    errs, nees = [], []
    for tid in solver.targets():
        est = solver.target_relative(tid)
        d = est.pose_xyt - sim.target_truth(tid)
        d[2] = wrap_angle(d[2])
        errs.append(d)
        nees.append(float(d @ np.linalg.solve(est.covariance, d)))
    return errs, nees


def rmse(errs: list[np.ndarray]) -> tuple[float, float]:
    e = np.array(errs)
    return float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))), float(np.degrees(np.sqrt(np.mean(e[:, 2] ** 2))))


def bench_outliers(n_seeds: int, probability: float = 0.05) -> dict:
    """Vision outliers (uniform +-0.5 rad on bearing and heading): Huber vs plain Gaussian factors."""
    cfg = MissionSimConfig(outlier_probability=probability)
    errs = {"huber": [], "gauss": [], "ekf": []}
    for seed in range(n_seeds):
        sim = simulate_mission(1000 + seed, cfg)
        for name, fc in (("huber", FactorConfig()), ("gauss", FactorConfig(robust=RobustKind.NONE))):
            est = Estimator(EstimatorConfig(factors=fc))
            for m in sim.measurements:
                est.add(m)
            errs[name] += target_errors(est, sim)[0]
        ekf = ThesisEKF()
        for m in sim.measurements:
            ekf.add(m)
        errs["ekf"] += target_errors(ekf, sim)[0]
    return {
        "outlier_probability": probability,
        "outliers_isam2_huber_rmse_m": rmse(errs["huber"])[0],
        "outliers_isam2_gauss_rmse_m": rmse(errs["gauss"])[0],
        "outliers_ekf_rmse_m": rmse(errs["ekf"])[0],
    }


def bench_accuracy(n_seeds: int) -> dict:
    names = ("isam2", "batch", "ekf", "ekf_joint")
    errs = {n: [] for n in names}
    nees = {n: [] for n in names}
    n_meas, add_ms, per_seed = 0, [], []
    for seed in range(n_seeds):
        sim = simulate_mission(seed)
        n_meas += len(sim.measurements)
        est = Estimator()
        for m in sim.measurements:
            r = est.add(m)
            add_ms.append(r.update_ms)
        solvers = {
            "isam2": est,
            "batch": BatchSolution.from_estimator(est),
            "ekf": ThesisEKF(EkfConfig(revisit=RevisitMode.RELOCALIZE)),
            "ekf_joint": ThesisEKF(EkfConfig(revisit=RevisitMode.JOINT)),
        }
        for n in ("ekf", "ekf_joint"):
            for m in sim.measurements:
                solvers[n].add(m)
        row = {}
        for n, s in solvers.items():
            e, q = target_errors(s, sim)
            errs[n] += e
            nees[n] += q
            row[n] = rmse(e)[0]
        per_seed.append(row)
    out = {"seeds": n_seeds, "measurements": n_meas, "targets_evaluated": len(errs["isam2"])}
    for n in names:
        out[f"{n}_rmse_m"], out[f"{n}_rmse_deg"] = rmse(errs[n])
    k = len(nees["isam2"])
    out["nees_mean"] = float(np.mean(nees["isam2"]))
    out["nees_lo"] = float(chi2.ppf(0.025, 3 * k) / k)
    out["nees_hi"] = float(chi2.ppf(0.975, 3 * k) / k)
    out["nees_batch_mean"] = float(np.mean(nees["batch"]))
    out["nees_ekf_mean"] = float(np.mean(nees["ekf"]))
    out["nees_ekf_joint_mean"] = float(np.mean(nees["ekf_joint"]))
    out["mission_update_ms_p50"] = float(np.median(add_ms))
    out["isam2_better_than_ekf_seeds"] = int(sum(r["isam2"] < r["ekf"] for r in per_seed))
    return out


# ------------------------------------------------------------------ 3
def loop_trajectory(n_poses: int, loop_every: int, rng: np.random.Generator):
    """Odometry around closed 100-gons through the reference, a back-at-reference coincidence at each closure."""
    ms = [PoseCoincidence(robot(0), REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-4]))]
    k = 0
    while k < n_poses:
        radius = rng.uniform(1.5, 3.0)
        side = 2 * radius * math.sin(math.pi / loop_every)
        for i in range(loop_every):
            beta = (2 * math.pi / loop_every) if i else rng.uniform(-math.pi, math.pi)
            sb, sd = 0.002 + 0.02 * abs(beta) + 0.01 * side, 0.002 + 0.02 * side
            ms.append(OdometryStep(robot(k), robot(k + 1), beta + rng.normal(0, sb), side + rng.normal(0, sd), sb, sd))
            k += 1
            if k >= n_poses:
                break
        else:
            ms.append(PoseCoincidence(robot(k), REFERENCE, 0.0, 0.0, 0.0, np.diag([4e-4, 4e-4, 1e-4])))
    return ms


def bench_latency(checkpoints=(1000, 5000, 10000), loop_every: int = 100, window: int = 500,
                  config: EstimatorConfig | None = None) -> dict:
    rng = np.random.default_rng(7)
    ms = loop_trajectory(max(checkpoints), loop_every, rng)
    est = Estimator(config)
    upd, marg, joint, closure = {}, {}, {}, {}
    k = 0
    times: list[tuple[int, float, bool]] = []
    mtimes: list[tuple[int, float]] = []
    jtimes: list[tuple[int, float]] = []
    cpu: list[tuple[int, float]] = []
    for m in ms:
        c0 = time.thread_time()
        r = est.add(m)
        c1 = time.thread_time()
        if not r.ok:
            raise RuntimeError(f"latency run: {r.reason}")
        is_closure = isinstance(m, PoseCoincidence) and m.to_key == REFERENCE
        if isinstance(m, OdometryStep):
            k = m.to_key.index
        times.append((k, r.update_ms, is_closure))
        cpu.append((k, (c1 - c0) * 1e3))
        if any(c - window < k <= c for c in checkpoints) and isinstance(m, OdometryStep):
            t0 = time.perf_counter()
            est.pose(m.to_key)  # marginal of the current pose (cache was cleared by the update)
            mtimes.append((k, (time.perf_counter() - t0) * 1e3))
            if k % 50 == 0:
                t0 = time.perf_counter()
                est.relative(REFERENCE, m.to_key)  # joint marginal + between-Jacobians
                jtimes.append((k, (time.perf_counter() - t0) * 1e3))
    for c in checkpoints:
        w = [t for kk, t, _ in times if c - window < kk <= c]
        wc = [t for kk, t, cl in times if c - window < kk <= c and cl]
        tag = f"{c // 1000}k"
        upd[f"update_ms_p50_{tag}"] = float(np.percentile(w, 50))
        upd[f"update_ms_p95_{tag}"] = float(np.percentile(w, 95))
        upd[f"update_ms_max_{tag}"] = float(np.max(w))
        wcpu = [t for kk, t in cpu if c - window < kk <= c]
        upd[f"update_cpu_ms_p50_{tag}"] = float(np.percentile(wcpu, 50))
        upd[f"update_cpu_ms_p95_{tag}"] = float(np.percentile(wcpu, 95))
        closure[f"closure_update_ms_p50_{tag}"] = float(np.median(wc)) if wc else float("nan")
        marg[f"marginal_ms_p50_{tag}"] = float(np.median([t for kk, t in mtimes if c - window < kk <= c]))
        joint[f"relative_ms_p50_{tag}"] = float(np.median([t for kk, t in jtimes if c - window < kk <= c]))
    return {**upd, **closure, **marg, **joint, "latency_loop_every": loop_every, "latency_window": window}


# ------------------------------------------------------------------ 4
def w10000_steps(max_poses: int | None):
    graph, initial = gtsam.load2D(gtsam.findExampleDataFile("w10000"))
    n = initial.size() if max_poses is None else min(max_poses, initial.size())
    by_pose: list[list] = [[] for _ in range(n)]
    for i in range(graph.size()):
        f = graph.at(i)
        top = max(f.keys())
        if top < n:
            by_pose[top].append(f)
    prior_sigmas = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))
    prior = gtsam.PriorFactorPose2(0, initial.atPose2(0), prior_sigmas)
    by_pose[0].insert(0, prior)
    steps = []
    for k in range(n):
        g = gtsam.NonlinearFactorGraph()
        for f in by_pose[k]:
            g.add(f)
        v = gtsam.Values()
        v.insert(k, initial.atPose2(k))
        steps.append((g, v))
    full = gtsam.NonlinearFactorGraph()
    init = gtsam.Values()
    for k, (g, v) in enumerate(steps):
        full.push_back(g)
        init.insert(k, v.atPose2(k))
    return steps, full, init


def bench_w10000(max_poses: int | None, rounds: int = 3) -> dict:
    """Alternate plain / ours `rounds` times (the machine is shared: medians), then batch LM once.

    Both loops use the same ISAM2Params: the Estimator's (relinearise every update, partial check)
    with GTSAM's default threshold 0.1 instead of the mission's 0.05, because w10000 closes ~5 loops
    per pose and 0.05 made a run ~4x slower for no better final error. Relinearising every update
    matters for the comparison: with GTSAM's relinearizeSkip=10 the plain loop skips the
    back-substitution on 9 of 10 updates, while any online user (and our estimator, which reads
    the touched poses to catch NaNs) pays it on every update; that cost alone was +43 % of the
    update time at 3000 poses. `w10000_plain_with_estimate_s` is the plain loop that also reads
    the newest pose each step.
    """
    steps, full, init = w10000_steps(max_poses)
    cfg = EstimatorConfig(anchor_reference=False, relinearize_threshold=0.1, relinearize_skip=1)
    plain_s, ours_s, plain_est_s = [], [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        isam = gtsam.ISAM2(cfg.isam2_params())  # plain ISAM2 loop, same params
        for g, v in steps:
            isam.update(g, v)
        plain_est = isam.calculateEstimate()
        plain_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        isam = gtsam.ISAM2(cfg.isam2_params())  # plain loop reading the newest pose, as an online user does
        for g, v in steps:
            isam.update(g, v)
            isam.calculateEstimatePose2(v.keys()[0])
        plain_est_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        est = Estimator(cfg)  # ours: the same update path as Estimator.add
        for g, v in steps:
            est.add_factors(g, v)
        ours_est = est.estimate()
        ours_s.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    batch = gtsam.LevenbergMarquardtOptimizer(full, init).optimize()
    batch_s = time.perf_counter() - t0
    return {
        "w10000_poses": len(steps),
        "w10000_factors": int(full.size()),
        "w10000_rounds": rounds,
        "w10000_ours_s": float(np.median(ours_s)),
        "w10000_plain_isam2_s": float(np.median(plain_s)),
        "w10000_plain_with_estimate_s": float(np.median(plain_est_s)),
        "w10000_ours_runs_s": ours_s,
        "w10000_plain_runs_s": plain_s,
        "w10000_batch_s": batch_s,
        "w10000_final_error_ours": float(full.error(ours_est)),
        "w10000_final_error_plain": float(full.error(plain_est)),
        "w10000_final_error_batch": float(full.error(batch)),
    }


def plot_mission(path: str, seed: int = 2) -> None:
    """Truth, iSAM2 and thesis-EKF trajectory and targets (2-sigma ellipses, x10) of one simulated mission."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    from factors.measurements import NodeKind

    sim = simulate_mission(seed)
    est, ekf = Estimator(), ThesisEKF()
    for m in sim.measurements:
        est.add(m)
        ekf.add(m)
    values = est.estimate()
    robots = sorted(k for k in sim.truth if k.kind is NodeKind.ROBOT)
    truth = np.array([sim.truth[k][:2] for k in robots])
    from factors.keys import to_gtsam

    smooth = np.array([[values.atPose2(to_gtsam(k)).x(), values.atPose2(to_gtsam(k)).y()] for k in robots])
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(truth[:, 0], truth[:, 1], "-", color="0.6", lw=0.8, label="true path")
    ax.plot(smooth[:, 0], smooth[:, 1], "-", color="tab:blue", lw=0.8, alpha=0.7, label="iSAM2 path (smoothed)")

    def ellipse(p, cov, color):
        w, v = np.linalg.eigh(cov[:2, :2])
        ang = math.degrees(math.atan2(v[1, 1], v[0, 1]))
        ax.add_patch(Ellipse(p[:2], *(2 * 2 * 10 * np.sqrt(w[::-1])), angle=ang, fill=False, color=color))

    for tid in est.targets():
        t = sim.target_truth(tid)
        ax.plot(*t[:2], "k*", ms=12)
        ax.annotate(f"T{tid}", t[:2] + 0.1)
        for solver, color in ((est, "tab:blue"), (ekf, "tab:red")):
            r = solver.target_relative(tid)
            ax.plot(*r.pose_xyt[:2], "o", color=color, ms=4)
            ellipse(r.pose_xyt, r.covariance, color)
    ax.plot(0, 0, "ks", ms=8, label="reference R")
    ax.plot([], [], "o", color="tab:blue", label="iSAM2 target, 2σ x10")
    ax.plot([], [], "o", color="tab:red", label="thesis EKF target, 2σ x10")
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"simulated mission seed {seed}: {len(sim.measurements)} measurements")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True, help="output JSON path")
    ap.add_argument("--quick", action="store_true", help="fewer poses on w10000 (~1-2 min total)")
    ap.add_argument("--seeds", type=int, default=None, help="accuracy seeds (default 20 quick, 40 full)")
    ap.add_argument("--w10000-rounds", type=int, default=None, help="alternating timing rounds (3 quick, 1 full)")
    ap.add_argument("--plot", default=None, help="also draw one simulated mission to this PNG")
    args = ap.parse_args(argv)
    if args.plot:
        plot_mission(args.plot)
    out: dict = {"quick": bool(args.quick)}
    t0 = time.perf_counter()
    acc = bench_accuracy(args.seeds or (20 if args.quick else 40))
    out.update(acc)
    print(f"[1] accuracy over {acc['seeds']} seeds, {acc['targets_evaluated']} targets, identical measurements")
    for n in ("isam2", "batch", "ekf", "ekf_joint"):
        print(f"    {n:10s} rmse {acc[f'{n}_rmse_m'] * 100:6.2f} cm  {acc[f'{n}_rmse_deg']:6.3f} deg")
    print(f"    isam2/ekf {acc['isam2_rmse_m'] / acc['ekf_rmse_m']:.3f} (target <= 0.5)   "
          f"isam2/ekf_joint {acc['isam2_rmse_m'] / acc['ekf_joint_rmse_m']:.3f}   "
          f"isam2/batch {acc['isam2_rmse_m'] / acc['batch_rmse_m']:.4f} (target <= 1.02)")
    print(f"[2] NEES mean {acc['nees_mean']:.3f} band [{acc['nees_lo']:.3f}, {acc['nees_hi']:.3f}] "
          f"(batch {acc['nees_batch_mean']:.3f}, ekf {acc['nees_ekf_mean']:.3f}, "
          f"ekf_joint {acc['nees_ekf_joint_mean']:.3f})")
    outl = bench_outliers(6 if args.quick else 20)
    out.update(outl)
    print(f"[1b] {outl['outlier_probability']:.0%} vision outliers: "
          f"iSAM2 Huber {outl['outliers_isam2_huber_rmse_m'] * 100:.2f} cm, "
          f"Gaussian {outl['outliers_isam2_gauss_rmse_m'] * 100:.2f} cm, "
          f"thesis EKF {outl['outliers_ekf_rmse_m'] * 100:.2f} cm")
    lat = bench_latency()
    out.update(lat)
    print("[3] iSAM2 latency, return to the reference every 100 poses (last 500 updates before each mark)")
    for tag in ("1k", "5k", "10k"):
        print(f"    {tag:>3}: update p50 {lat[f'update_ms_p50_{tag}']:.3f} ms  "
              f"p95 {lat[f'update_ms_p95_{tag}']:.3f} ms  "
              f"max {lat[f'update_ms_max_{tag}']:.2f} ms  closure p50 {lat[f'closure_update_ms_p50_{tag}']:.2f} ms  "
              f"marginal p50 {lat[f'marginal_ms_p50_{tag}']:.3f} ms  "
              f"relative(R, x) p50 {lat[f'relative_ms_p50_{tag}']:.3f} ms")
        print(f"         thread CPU time: update p50 {lat[f'update_cpu_ms_p50_{tag}']:.3f} ms  "
              f"p95 {lat[f'update_cpu_ms_p95_{tag}']:.3f} ms")
    w = bench_w10000(2000 if args.quick else None, rounds=args.w10000_rounds or (3 if args.quick else 1))
    out.update(w)
    ratio = w["w10000_ours_s"] / w["w10000_plain_isam2_s"]
    err_ratio = w["w10000_final_error_ours"] / w["w10000_final_error_batch"]
    out["w10000_overhead_ratio"] = ratio
    out["w10000_error_ratio_vs_batch"] = err_ratio
    print(f"[4] w10000 ({w['w10000_poses']} poses, {w['w10000_factors']} factors, median of {w['w10000_rounds']} "
          f"alternating runs): ours {w['w10000_ours_s']:.2f} s, plain ISAM2 {w['w10000_plain_isam2_s']:.2f} s, "
          f"ratio {ratio:.3f} (target <= 1.2); plain reading the newest pose {w['w10000_plain_with_estimate_s']:.2f} s "
          f"(ours/that {w['w10000_ours_s'] / w['w10000_plain_with_estimate_s']:.3f}); "
          f"batch LM {w['w10000_batch_s']:.2f} s")
    print(f"    final error ours {w['w10000_final_error_ours']:.4f} plain {w['w10000_final_error_plain']:.4f} "
          f"batch {w['w10000_final_error_batch']:.4f}  ours/batch {err_ratio:.4f} (target <= 1.01)")
    out["bench_s"] = time.perf_counter() - t0
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2))
    print(f"wrote {args.json} ({out['bench_s']:.0f} s)")
    figures = {k: out[k] for k in (
        "seeds", "isam2_rmse_m", "batch_rmse_m", "ekf_rmse_m", "isam2_rmse_deg", "ekf_rmse_deg", "nees_mean",
        "nees_lo", "nees_hi", "update_ms_p50_10k", "update_ms_p95_10k", "update_cpu_ms_p95_10k",
        "marginal_ms_p50_10k", "w10000_poses", "w10000_overhead_ratio", "w10000_error_ratio_vs_batch")}
    write_result("backend", command_line("backend", argv), figures, headline(
        figure="target position RMSE", unit="cm", ours=100 * out["isam2_rmse_m"], peer_name="thesis EKF",
        peer=100 * out["ekf_rmse_m"], target="<= 0.5"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
