"""The run report: `logs/<run>/report.md`, PNG plots and `result.json`.

Figures (matplotlib, Agg): true vs estimated walls and obstacles, the
estimated and true trajectory, targets with 2-sigma covariance ellipses and
the graph edges, and the covered configuration space (fraction of headings
covered Yes per cell). `result.json` carries the mission's result keys. Truth comes
from the simulator's world, expressed in the reference frame (the start
pose), and is used here only to evaluate.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)

NAV_POS_TOL_M = 0.10
NAV_YAW_TOL_DEG = 3.0


@dataclass(frozen=True)
class Truth:
    """Simulator truth in the reference frame (x, y, theta; metres, radians)."""

    walls: np.ndarray  # (W, 4)
    obstacles: list  # list of (K, 2) polygons
    targets: dict  # id -> (3,)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def to_frame(ref_wTb, pts_xy: np.ndarray) -> np.ndarray:
    """World (N, 2) points -> the frame of pose ref_wTb."""
    x, y, th = ref_wTb
    c, s = math.cos(th), math.sin(th)
    p = np.asarray(pts_xy, float).reshape(-1, 2) - [x, y]
    return np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]], 1)


def pose_to_frame(ref_wTb, pose) -> np.ndarray:
    xy = to_frame(ref_wTb, np.asarray(pose[:2], float))[0]
    return np.array([xy[0], xy[1], wrap_angle(pose[2] - ref_wTb[2])])


def truth_from_world(world, ref_wTb, trajectory_world=None) -> Truth:
    segs = np.asarray(world.wall_segments(), float).reshape(-1, 4)
    walls = np.concatenate([to_frame(ref_wTb, segs[:, :2]), to_frame(ref_wTb, segs[:, 2:])], 1)
    obst = [to_frame(ref_wTb, np.asarray(p, float)) for p in world.obstacle_footprints()]
    tg = {int(t.target_id): pose_to_frame(ref_wTb, (t.x, t.y, t.theta)) for t in world.targets}
    traj = np.zeros((0, 3))
    if trajectory_world is not None and len(trajectory_world):
        traj = np.array([pose_to_frame(ref_wTb, p) for p in trajectory_world])
    return Truth(walls, obst, tg, traj)


def _seg_point_dist(p, segs) -> float:
    a, b = segs[:, :2], segs[:, 2:]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, 1) / np.maximum(np.sum(ab * ab, 1), 1e-12), 0, 1)
    return float(np.min(np.linalg.norm(p - (a + t[:, None] * ab), axis=1)))


def wall_errors_m(est_walls: np.ndarray, true_walls: np.ndarray) -> np.ndarray:
    """Distance of each estimated wall's endpoints and midpoint to the nearest true wall segment."""
    out = []
    for s in np.asarray(est_walls, float).reshape(-1, 4):
        for p in (s[:2], s[2:], 0.5 * (s[:2] + s[2:])):
            out.append(_seg_point_dist(p, true_walls))
    return np.asarray(out)


def nav_errors(nav_truth: list[tuple[np.ndarray, np.ndarray]]):
    """[(reached true pose, asked target true pose)] -> (pos errors m, yaw errors deg, success flags)."""
    pe, ye, ok = [], [], []
    for got, want in nav_truth:
        if got is None:
            pe.append(math.inf), ye.append(math.inf), ok.append(False)
            continue
        e = math.hypot(got[0] - want[0], got[1] - want[1])
        y = abs(math.degrees(wrap_angle(got[2] - want[2])))
        pe.append(e), ye.append(y), ok.append(e <= NAV_POS_TOL_M and y <= NAV_YAW_TOL_DEG)
    return np.asarray(pe), np.asarray(ye), np.asarray(ok, bool)


NEES_CONSISTENT_MEDIAN = 2.366
"""median of a chi-square with 3 degrees of freedom: the target NEES median of an honest estimator."""


def target_nees(est_xyt, cov, true_xyt) -> float:
    """Normalised estimation error squared of one target pose, e^T C^-1 e (e = estimate - truth, yaw
    wrapped; C its reported 3x3 covariance in the reference frame). Honest uncertainties give a chi-square
    with 3 degrees of freedom (median `NEES_CONSISTENT_MEDIAN`); NaN for a covariance that is not positive definite."""
    e = np.array([est_xyt[0] - true_xyt[0], est_xyt[1] - true_xyt[1], wrap_angle(est_xyt[2] - true_xyt[2])], float)
    c = np.asarray(cov, float).reshape(3, 3)
    try:
        return float(e @ np.linalg.solve(c, e)) if np.all(np.linalg.eigvalsh(0.5 * (c + c.T)) > 0) else math.nan
    except np.linalg.LinAlgError:
        return math.nan


def metrics(result, truth: Truth | None, nav_truth: list | None = None, wall_s: float | None = None) -> dict:
    """The result.json keys (targets, edges, navigation, errors against truth)."""
    pos_err, yaw_err, nees = [], [], []
    if truth is not None:
        for tid, (p, c) in result.target_estimates.items():
            t = truth.targets.get(int(tid))
            if t is not None:
                pos_err.append(math.hypot(p[0] - t[0], p[1] - t[1]))
                yaw_err.append(abs(math.degrees(wrap_angle(p[2] - t[2]))))
                nees.append(target_nees(p, c, t))
    g = result.graph
    edges = list(g.edges) if g is not None else []
    n_tg = len(result.targets_found)
    pe, ye, ok = nav_errors(nav_truth or [])
    finite = pe[np.isfinite(pe)]
    out = {
        "targets_total": int(result.targets_total),
        "targets_found": int(n_tg),
        "images_taken": int(result.images_taken),
        "travel_m": round(float(result.travel_m), 3),
        "search_images": int(result.search_images),
        "search_travel_m": round(float(result.search_travel_m), 3),
        "target_pos_err_m_median": _med(pos_err),
        "target_yaw_err_deg_median": _med(yaw_err),
        "target_pos_err_m_max": round(float(max(pos_err)), 4) if pos_err else None,
        "target_nees_median": _med(nees),
        # the edges driven (all pairs, or the sparse graph's): a pair never planned is not a failed edge
        "edges_total": int(len(edges)),
        "edges_ok": int(sum(1 for e in edges if e.ok)),
        "edges_all_pairs": int(n_tg * (n_tg - 1) // 2),
        "edge_policy": str(getattr(result, "edge_policy", "") or ""),
        "graph_travel_m": round(float(getattr(result, "graph_travel_m", 0.0)), 3),
        "nav_trials": int(len(ok)),
        "nav_success_rate": round(float(ok.mean()), 3) if len(ok) else None,
        "nav_pos_err_m_median": _med(list(finite)),
        "wall_s": round(float(wall_s if wall_s is not None else result.wall_s), 2),
    }
    if truth is not None and result.room is not None and result.room.walls.shape[0]:
        out["wall_err_m_median"] = _med(list(wall_errors_m(result.room.walls, truth.walls)))
    return out


def _med(v) -> float | None:
    v = [float(x) for x in v if np.isfinite(x)]
    return round(float(np.median(v)), 4) if v else None


# ------------------------------------------------------------------ plots
def _ellipse(ax, xy, cov2, color, nsig=2.0):
    w, v = np.linalg.eigh(np.asarray(cov2, float)[:2, :2])
    w = np.sqrt(np.maximum(w, 0)) * nsig
    t = np.linspace(0, 2 * math.pi, 60)
    pts = (v @ np.stack([w[0] * np.cos(t), w[1] * np.sin(t)])).T + xy
    ax.plot(pts[:, 0], pts[:, 1], color=color, lw=1)


def _draw_truth_map(ax, truth: Truth | None):
    if truth is None:
        return
    for i, s in enumerate(truth.walls):
        ax.plot([s[0], s[2]], [s[1], s[3]], color="0.55", lw=3, alpha=0.6, label="true walls" if i == 0 else None)
    for i, p in enumerate(truth.obstacles):
        q = np.vstack([p, p[:1]])
        ax.fill(q[:, 0], q[:, 1], color="0.8", alpha=0.8, label="true obstacles" if i == 0 else None)


def _draw_est_map(ax, room):
    if room is None:
        return
    x0, y0, x1, y1 = room.bounds
    ax.imshow(np.where(room.free.T, 1.0, np.nan), origin="lower", extent=(x0, x1, y0, y1), cmap="Greens",
              vmin=0, vmax=3, alpha=0.5)
    if room.points.shape[0]:
        ax.scatter(room.points[:, 0], room.points[:, 1], s=1, c="tab:blue", alpha=0.25, label="triangulated points")
    if room.obstacle_points.shape[0]:
        ax.scatter(room.obstacle_points[:, 0], room.obstacle_points[:, 1], s=2, c="tab:red", alpha=0.5,
                   label="obstacle points")
    for i, s in enumerate(room.walls):
        ax.plot([s[0], s[2]], [s[1], s[3]], color="tab:blue", lw=1.5, label="estimated walls" if i == 0 else None)


def _fit_view(ax, truth: Truth | None, room, margin_m: float = 0.5) -> None:
    """Axis limits around the true walls, the free cells and the estimated walls (the map's grid reaches
    further, over every scan's bound, and would leave most of the plot empty)."""
    xs, ys = [0.0], [0.0]
    if truth is not None and len(truth.walls):
        w = np.asarray(truth.walls, float)
        xs += [w[:, [0, 2]].min(), w[:, [0, 2]].max()]
        ys += [w[:, [1, 3]].min(), w[:, [1, 3]].max()]
    if room is not None and room.free.any():
        c = room.free_centres()
        xs += [c[:, 0].min(), c[:, 0].max()]
        ys += [c[:, 1].min(), c[:, 1].max()]
    if room is not None and len(room.walls):
        w = np.asarray(room.walls, float)
        xs += [w[:, [0, 2]].min(), w[:, [0, 2]].max()]
        ys += [w[:, [1, 3]].min(), w[:, [1, 3]].max()]
    ax.set_xlim(min(xs) - margin_m, max(xs) + margin_m)
    ax.set_ylim(min(ys) - margin_m, max(ys) + margin_m)


def _legend(ax) -> None:
    """A legend when something is labelled (a report rebuilt from a short log may have nothing to label)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=7)


def write_report(run_dir: str | Path, result, truth: Truth | None = None, nav_truth: list | None = None,
                 trajectory_est: np.ndarray | None = None, extra: dict | None = None,
                 command: str = "") -> dict:
    """Write report.md, the PNGs and result.json into run_dir; returns the metrics dict."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    met = metrics(result, truth, nav_truth)
    if extra:
        met.update(extra)
    (run / "result.json").write_text(json.dumps(met, indent=2, allow_nan=False))
    figs = []

    # 1. map: true vs estimated walls and obstacles
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_truth_map(ax, truth)
    _draw_est_map(ax, result.room)
    ax.plot([0], [0], "k*", ms=12, label="reference")
    _fit_view(ax, truth, result.room)
    ax.set_aspect("equal"), _legend(ax), ax.set_title("Room: truth (grey) vs estimate")
    ax.set_xlabel("x [m] (reference frame)"), ax.set_ylabel("y [m]")
    fig.savefig(run / "map.png", dpi=110, bbox_inches="tight"), plt.close(fig)
    figs.append(("map.png", "True (grey) vs estimated walls (blue lines), triangulated points, obstacle points "
                 "(red) and the estimated free space (green)."))

    # 2. trajectory + targets + graph
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_truth_map(ax, truth)
    if truth is not None and truth.trajectory.shape[0]:
        ax.plot(truth.trajectory[:, 0], truth.trajectory[:, 1], color="tab:orange", lw=0.8, alpha=0.8,
                label="true trajectory")
    if trajectory_est is None:
        trajectory_est = getattr(result, "trajectory_est", None)
    if trajectory_est is not None and len(trajectory_est):
        te = np.asarray(trajectory_est)
        ax.plot(te[:, 0], te[:, 1], color="tab:blue", lw=0.8, ls="--", alpha=0.8, label="estimated trajectory")
    st = np.array([[s.x_m, s.y_m] for s in result.stops]) if result.stops else np.zeros((0, 2))
    if st.shape[0]:
        ax.scatter(st[:, 0], st[:, 1], marker="s", s=25, c="tab:purple", label="stops (12 images)")
    g = result.graph
    if g is not None:
        for e in g.edges:
            try:
                a, b = g.node(e.from_id), g.node(e.to_id)
            except KeyError:
                continue
            ax.plot([a.x_m, b.x_m], [a.y_m, b.y_m], color="tab:green" if e.ok else "tab:red",
                    ls="-" if e.ok else ":", lw=1.2)
    for tid, (p, c) in result.target_estimates.items():
        ax.plot(p[0], p[1], "o", color="tab:blue", ms=5)
        ax.arrow(p[0], p[1], 0.3 * math.cos(p[2]), 0.3 * math.sin(p[2]), head_width=0.06, color="tab:blue")
        _ellipse(ax, p[:2], np.asarray(c)[:2, :2] * 100.0, "tab:blue")
        ax.annotate(f"T{tid}", (p[0] + 0.1, p[1] + 0.1), fontsize=8)
    if truth is not None:
        for _tid, t in truth.targets.items():
            ax.plot(t[0], t[1], "x", color="k", ms=7)
    ax.plot([0], [0], "k*", ms=12)
    ax.set_aspect("equal"), _legend(ax)
    ax.set_title("Trajectory, targets (x truth, o estimate, ellipse 2σ x10), graph edges")
    fig.savefig(run / "trajectory.png", dpi=110, bbox_inches="tight"), plt.close(fig)
    figs.append(("trajectory.png", "True and estimated trajectories, stops, targets with 2-sigma covariance "
                 "ellipses magnified 10x (x = truth), graph edges (green ok, red dotted N/A)."))

    # 3. covered configuration space
    if result.coverage_xy_fraction is not None and result.room is not None:
        fig, ax = plt.subplots(figsize=(7, 6))
        x0, y0, x1, y1 = result.room.bounds
        im = ax.imshow(result.coverage_xy_fraction.T, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis",
                       vmin=0, vmax=1)
        _draw_truth_map(ax, truth)
        if st.shape[0]:
            ax.scatter(st[:, 0], st[:, 1], marker="s", s=20, c="w", edgecolors="k")
        fig.colorbar(im, ax=ax, label="fraction of headings covered Yes")
        ax.set_aspect("equal"), ax.set_title(f"Covered configuration space ({100 * result.coverage_fraction:.0f}% Yes)")
        fig.savefig(run / "coverage.png", dpi=110, bbox_inches="tight"), plt.close(fig)
        figs.append(("coverage.png", "Per cell, the fraction of the 72 heading bins covered Yes by the SICs of "
                     "the images taken (two Maybes count as a Yes)."))
    if result.reference_image is not None:
        plt.imsave(run / "reference.png", result.reference_image, cmap="gray")
        figs.append(("reference.png", f"The reference image (node {result.reference_key})."))

    lines = ["# visnav run report", "", f"`{command}`" if command else "", "",
             f"Result: **{result.reason}**; {len(result.targets_found)}/{result.targets_total} targets, "
             f"{result.images_taken} images, {result.travel_m:.1f} m travelled, {met['wall_s']} s wall.", "",
             "## Figures", ""]
    lines += ["| key | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in met.items()] + [""]
    if result.graph is not None:
        lines += ["## The graph of targets (slide 39)", "", "```", result.graph.table(), "```", ""]
    for name, cap in figs:
        lines += [f"![{name}]({name})", "", cap, ""]
    (run / "report.md").write_text("\n".join(lines))
    return met
