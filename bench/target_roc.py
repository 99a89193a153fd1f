"""ROC of target matching on simulated views with the true overlap known (seed slide 21).

For every shipped world, the target images are rendered at the world's target
poses, then many views are rendered at random free poses: half near a target
(0.2-4 m, heading within 70 degrees of the target's), half anywhere in the
world with any heading. Each (view, target) pair is scored by
`TargetMatcher` (verified inliers).

True overlap (ground truth, from the geometry, no images): a 16x12 grid of
pixels of the target image is cast into the world; the rays that hit a wall
or obstacle face give the target's visible wall points. The overlap of a
view is the share of those points that are inside the view's image and not
occluded from it. A pair is
- positive ("truly overlaps") when overlap >= POSITIVE_OVERLAP (0.5),
- negative when overlap <= NEGATIVE_OVERLAP (0.05),
- ambiguous in between (reported, not in the ROC).

Thresholds: YES = 1.5 x the largest score of any negative pair (at least +5
above it): FPR 0 with margin; MAYBE = the smallest score with FPR <=
MAYBE_MAX_FPR (1 %), at least 8.

Also times `TargetMatcher.match` of one image against 20 target images.

    python -m bench.target_roc --json OUT [--quick] [--camera ideal|realistic] [--png ROC.png]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result
from frontend.features import extract
from frontend.target_match import MatchLevel, TargetMatcher, TargetThresholds
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

POSITIVE_OVERLAP = 0.5
NEGATIVE_OVERLAP = 0.05
MAYBE_MAX_FPR = 0.01
GRID = (16, 12)


def _faces_array(world) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    fs = world.faces()
    a = np.array([f.a for f in fs], float)
    b = np.array([f.b for f in fs], float)
    h = np.array([f.height_m for f in fs], float)
    return a, b, h


def _cast(origin: np.ndarray, dirs: np.ndarray, faces) -> tuple[np.ndarray, np.ndarray]:
    """2-D ray casting: (K, 2) unnormalised horizontal dirs from origin -> (hit s, face index); s=inf if none."""
    a, b, _ = faces
    e = b - a  # (F, 2)
    # origin + s d = a + t e
    den = dirs[:, None, 0] * (-e[None, :, 1]) - dirs[:, None, 1] * (-e[None, :, 0])
    rx = a[None, :, 0] - origin[0]
    ry = a[None, :, 1] - origin[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (rx * (-e[None, :, 1]) - ry * (-e[None, :, 0])) / den
        t = (dirs[:, None, 0] * ry - dirs[:, None, 1] * rx) / den
    ok = (np.abs(den) > 1e-12) & (s > 1e-9) & (t >= 0) & (t <= 1)
    s = np.where(ok, s, np.inf)
    idx = np.argmin(s, axis=1)
    return s[np.arange(s.shape[0]), idx], idx


def _centre(camera, wTb) -> np.ndarray:
    x, y, th = wTb
    o = camera.forward_offset_m
    return np.array([x + o * math.cos(th), y + o * math.sin(th)])


def visible_wall_points(camera, faces, wTb) -> np.ndarray:
    """(M, 3) world wall points seen through a pixel grid from pose wTb."""
    cam = camera.ideal()
    u, v = np.meshgrid(np.linspace(20, cam.width_px - 20, GRID[0]), np.linspace(20, cam.height_px - 20, GRID[1]))
    rays = cam.pixels_to_ideal_rays(np.stack([u.ravel(), v.ravel()], 1))
    th = wTb[2]
    fwd = np.array([math.cos(th), math.sin(th)])
    left = np.array([-math.sin(th), math.cos(th)])
    d2 = rays[:, 2:3] * fwd + (-rays[:, 0:1]) * left
    c = _centre(cam, wTb)
    s, idx = _cast(c, d2, faces)
    z = cam.height_m - s * rays[:, 1]
    ok = np.isfinite(s) & (z >= 0) & (z <= faces[2][idx])
    p = c + s[:, None] * d2
    return np.column_stack([p[ok], z[ok]])


def overlap(camera, faces, points_w: np.ndarray, wTb) -> float:
    if points_w.shape[0] == 0:
        return 0.0
    _, vis = camera.ideal().project_world(points_w, wTb)
    c = _centre(camera, wTb)
    d2 = points_w[:, :2] - c
    s, _ = _cast(c, d2, faces)
    unocc = s >= 1.0 - 1e-3  # the point itself is at s = 1
    return float(np.mean(vis & unocc))


def _random_free_pose(world, rng, near=None):
    x0, y0, x1, y1 = world.bounds
    for _ in range(2000):
        if near is None:
            x, y, th = rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-math.pi, math.pi)
        else:
            r = rng.uniform(0.2, 4.0)
            phi = rng.uniform(-math.pi, math.pi)
            x, y = near.x + r * math.cos(phi), near.y + r * math.sin(phi)
            th = near.theta + rng.uniform(-math.radians(70), math.radians(70))
        if world.is_free(x, y):
            return (float(x), float(y), float(th))
    return None


def collect(world_names, views_per_world: int, camera_profile: str, seed: int):
    rows = []  # (world, view_idx, target_id, score, overlap)
    timing_sets = []
    for wi, name in enumerate(world_names):
        world = load_world(shipped_world_path(name))
        robot = SimRobot(world, camera_profile=camera_profile, seed=seed + wi)
        cam = robot.camera
        faces = _faces_array(world)
        timgs = robot.target_images()
        tfeat = {tid: extract(img) for tid, img in timgs.items()}
        tposes = {t.target_id: (t.x, t.y, t.theta) for t in world.targets}
        tpts = {tid: visible_wall_points(cam, faces, p) for tid, p in tposes.items()}
        matcher = TargetMatcher(tfeat, cam)
        rng = np.random.default_rng(seed + 100 * wi)
        view_feats = []
        for k in range(views_per_world):
            near = world.targets[k % len(world.targets)] if k % 2 == 0 else None
            pose = _random_free_pose(world, rng, near)
            if pose is None:
                continue
            robot.teleport(pose)
            fv = extract(robot.capture())
            view_feats.append(fv)
            for m in matcher.match(fv):
                ov = overlap(cam, faces, tpts[m.target_id], pose)
                rows.append((name, k, m.target_id, m.score, ov, m.num_matches, pose))
        timing_sets.append((cam, tfeat, view_feats))
    return rows, timing_sets


def roc(scores_pos: np.ndarray, scores_neg: np.ndarray, thresholds: np.ndarray):
    tpr = np.array([np.mean(scores_pos >= t) for t in thresholds])
    fpr = np.array([np.mean(scores_neg >= t) for t in thresholds])
    return tpr, fpr


def choose(scores_pos, scores_neg):
    """(YES, MAYBE) thresholds from the measured scores (see the module docstring)."""
    neg_max = float(scores_neg.max()) if scores_neg.size else 0.0
    yes = int(max(math.ceil(1.5 * neg_max), neg_max + 5, 10))
    ts = np.arange(1, yes + 1)
    _, fpr = roc(scores_pos, scores_neg, ts)
    ok = ts[fpr <= MAYBE_MAX_FPR]
    maybe = int(min(max(int(ok[0]) if ok.size else yes, 8), yes))
    return yes, maybe


def time_matching(timing_sets, n_targets=20, repeats=10):
    """Median ms of TargetMatcher.match for one image vs 20 target images (targets = world views)."""
    cam, _, views = max(timing_sets, key=lambda s: len(s[2]))
    if len(views) < n_targets + 1:
        return math.nan, math.nan
    tg = {i: views[i] for i in range(n_targets)}
    m = TargetMatcher(tg, cam)
    q = views[n_targets:n_targets + repeats] or views[:1]
    ts, ts_brute = [], []
    for fv in q:
        t0 = time.perf_counter()
        m.match(fv)
        ts.append((time.perf_counter() - t0) * 1e3)
    # peer: no coarse gate (every target matched in full and verified)
    brute = TargetMatcher(tg, cam, TargetThresholds(coarse_features=100000, min_coarse_matches=0,
                                                    max_verify=100000))
    for fv in q:
        t0 = time.perf_counter()
        brute.match(fv)
        ts_brute.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts)), float(np.median(ts_brute))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--camera", default="ideal", choices=["ideal", "realistic"])
    ap.add_argument("--png", default=None, help="ROC figure (default: next to the JSON)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    worlds = ["room", "small"] if a.quick else ["room", "two_rooms", "small"]
    views = 30 if a.quick else 120
    t0 = time.perf_counter()
    rows, timing = collect(worlds, views, a.camera, a.seed)
    score = np.array([r[3] for r in rows])
    ov = np.array([r[4] for r in rows])
    pos, neg = score[ov >= POSITIVE_OVERLAP], score[ov <= NEGATIVE_OVERLAP]
    amb = score[(ov > NEGATIVE_OVERLAP) & (ov < POSITIVE_OVERLAP)]
    yes, maybe = choose(pos, neg)
    ts = np.arange(0, int(max(score.max(initial=0), yes)) + 2)
    tpr, fpr = roc(pos, neg, ts)
    th = TargetThresholds(yes_min_inliers=yes, maybe_min_inliers=maybe)
    lev_pos = [th.level(s) for s in pos]
    lev_neg = [th.level(s) for s in neg]
    ms, ms_brute = time_matching(timing)
    out = {
        "worlds": worlds, "camera": a.camera, "pairs": int(score.size), "positives": int(pos.size),
        "negatives": int(neg.size), "ambiguous": int(amb.size),
        "positive_overlap": POSITIVE_OVERLAP, "negative_overlap": NEGATIVE_OVERLAP,
        "yes_min_inliers": yes, "maybe_min_inliers": maybe,
        "neg_score_max": float(neg.max(initial=0)), "neg_score_p99": float(np.quantile(neg, 0.99)) if neg.size else 0,
        "tpr_yes": float(np.mean([lev is MatchLevel.YES for lev in lev_pos])) if pos.size else math.nan,
        "tpr_maybe_or_yes": float(np.mean([lev is not MatchLevel.NO for lev in lev_pos])) if pos.size else math.nan,
        "fpr_yes": float(np.mean([lev is MatchLevel.YES for lev in lev_neg])) if neg.size else math.nan,
        "fpr_maybe_or_yes": float(np.mean([lev is not MatchLevel.NO for lev in lev_neg])) if neg.size else math.nan,
        "match_20_targets_ms": ms, "match_20_targets_no_gate_ms": ms_brute,
        "speedup_vs_no_gate": ms_brute / ms if ms > 0 else math.nan,
        "roc": {"threshold": ts.tolist(), "tpr": tpr.tolist(), "fpr": fpr.tolist()},
        "wall_s": time.perf_counter() - t0,
    }
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1))
    figures = {k: out[k] for k in ("pairs", "positives", "negatives", "yes_min_inliers", "maybe_min_inliers", "tpr_yes",
                                   "fpr_yes", "tpr_maybe_or_yes", "fpr_maybe_or_yes", "match_20_targets_ms",
                                   "match_20_targets_no_gate_ms")}
    write_result("target_roc", command_line("target_roc", argv), figures, headline(
        figure="one image against 20 targets, median", unit="ms", ours=ms, peer_name="verifying every target",
        peer=ms_brute, target="ours <= 150 ms"))
    print(f"pairs {out['pairs']}: {pos.size} positive (overlap >= {POSITIVE_OVERLAP}), {neg.size} negative "
          f"(<= {NEGATIVE_OVERLAP}), {amb.size} ambiguous")
    print(" thr   TPR    FPR")
    for t, p, f in zip(ts, tpr, fpr):
        if t <= 20 or t % 5 == 0:
            print(f"{t:4d} {p:6.3f} {f:6.4f}")
    print(f"negatives: max score {out['neg_score_max']:.0f}, p99 {out['neg_score_p99']:.1f}")
    print(f"chosen: YES >= {yes} inliers (TPR {out['tpr_yes']:.3f}, FPR {out['fpr_yes']:.4f}); "
          f"MAYBE >= {maybe} (TPR yes|maybe {out['tpr_maybe_or_yes']:.3f}, FPR {out['fpr_maybe_or_yes']:.4f})")
    print(f"match 1 image vs 20 targets: {ms:.1f} ms median (no coarse gate: {ms_brute:.1f} ms, "
          f"ratio {out['speedup_vs_no_gate']:.2f}x)")
    png = a.png or str(Path(a.json).with_suffix(".png"))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
        ax[0].plot(fpr, tpr, ".-")
        for t in (maybe, yes):
            i = int(np.searchsorted(ts, t))
            if i < ts.size:
                ax[0].annotate(f">= {t}", (fpr[i], tpr[i]), textcoords="offset points", xytext=(8, -12))
                ax[0].plot(fpr[i], tpr[i], "o")
        ax[0].set_xscale("symlog", linthresh=1e-3)
        ax[0].set_xlabel(f"FPR (overlap <= {NEGATIVE_OVERLAP:.2f})")
        ax[0].set_ylabel(f"TPR (overlap >= {POSITIVE_OVERLAP:.2f})")
        ax[0].set_title(f"target matching ROC ({a.camera} camera, {score.size} pairs)")
        ax[0].grid(True, alpha=0.3)
        ax[1].scatter(ov, score, s=6, alpha=0.5)
        ax[1].axhline(yes, color="g", label=f"YES >= {yes}")
        ax[1].axhline(maybe, color="orange", label=f"MAYBE >= {maybe}")
        ax[1].set_yscale("symlog", linthresh=10)
        ax[1].set_xlabel("true overlap (share of target wall points visible)")
        ax[1].set_ylabel("score (verified inliers)")
        ax[1].legend()
        ax[1].grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        print(f"ROC figure: {png}")
    except (ImportError, OSError, ValueError) as exc:  # the figure is a by-product; the numbers are in the JSON
        print(f"no figure: {exc}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
