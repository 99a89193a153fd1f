"""Benchmark the simulator's ray-cast camera (target: 640x480 grayscale <= 15 ms median on 2 cores).

Renders N frames at random free poses in the shipped `room` world with the
ideal and the realistic camera (tilt + floor jitter + distortion: two remaps),
and measures two peers in the same run: a per-column Python loop doing the
same ray casting (the naive renderer the vectorised one replaces) and one plain
`cv2.remap` of a full frame with fixed maps (the floor of what any remap-based
renderer costs). Also reports SIFT keypoints per frame and SIFT+RANSAC inliers
between views 0.3 m apart.

    python -m bench.render --json OUT [--quick] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from bench.results import command_line, headline, write_result
from service.sim.render import Renderer
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path


def random_free_poses(world, n: int, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    grid = world.free_space_mask(0.1)
    xs, ys = grid.cell_centers()
    iy, ix = np.nonzero(grid.mask)
    j = rng.integers(0, len(ix), n)
    return [(float(xs[ix[k]]), float(ys[iy[k]]), float(rng.uniform(-math.pi, math.pi))) for k in j]


def naive_column_loop(r: Renderer, wTb) -> np.ndarray:
    """Peer: the same ray casting, one Python iteration per image column (walls only, no obstacles layers)."""
    x, y, th = wTb
    c, a = r.canvas, r.atlas
    ct, st = math.cos(th), math.sin(th)
    map_x = np.zeros((c.height_px, c.width_px), np.float32)
    map_y = np.zeros((c.height_px, c.width_px), np.float32)
    rows = np.arange(c.height_px, dtype=np.float64)
    yn = (rows - c.cy_px) / c.fy_px
    for u in range(c.width_px):
        xn = (u - c.cx_px) / c.fx_px
        dx, dy = ct + xn * st, st - xn * ct
        denom = dx * r._fe[:, 1] - dy * r._fe[:, 0]
        aox, aoy = r._fa[:, 0] - x, r._fa[:, 1] - y
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (aox * r._fe[:, 1] - aoy * r._fe[:, 0]) / denom
            t = (aox * dy - aoy * dx) / denom
        ok = (denom < 0) & (t >= 0) & (t <= 1) & (s > 0)
        if not ok.any():
            continue
        f = int(np.argmin(np.where(ok, s, np.inf)))
        tex = r._ftex[f]
        su = s[f]
        uu = (r._fu0[f] + t[f] * r._flen[f]) / a.tile_m[tex, 0]
        z = c.height_m - yn * su
        vv = -z / a.tile_m[tex, 1]
        map_x[:, u] = a.off_x[tex, 0] + (uu - math.floor(uu)) * a.w_px[tex, 0] - 0.5
        map_y[:, u] = a.off_y[tex, 0] + (vv - np.floor(vv)) * a.h_px[tex, 0] - 0.5
    return cv2.remap(a.gray, map_x, map_y, cv2.INTER_LINEAR)


def inliers(img1, img2, K) -> int:
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(img1, None)
    k2, d2 = sift.detectAndCompute(img2, None)
    if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
        return 0
    good = [m for m, n in cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance]
    if len(good) < 8:
        return 0
    p1 = np.float32([k1[g.queryIdx].pt for g in good])
    p2 = np.float32([k2[g.trainIdx].pt for g in good])
    E, mask = cv2.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, 1.0)
    return 0 if mask is None else int(mask.sum())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", type=Path, required=True, help="write results here")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="50 frames, fewer peer frames")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    n = 50 if args.quick else args.frames
    n_peer = 5 if args.quick else 20
    world = load_world(shipped_world_path("room"))
    rng = np.random.default_rng(args.seed)
    poses = random_free_poses(world, n, rng)

    ideal = SimRobot(world, "ideal", seed=args.seed)
    real = SimRobot(world, "realistic", seed=args.seed)
    for rb in (ideal, real):  # warm-up: atlas, undistortion cache
        rb.render_at(poses[0])

    def timed(fn, items):
        ts = []
        for p in items:
            t0 = time.perf_counter()
            fn(p)
            ts.append((time.perf_counter() - t0) * 1e3)
        return np.array(ts)

    t_ideal = timed(ideal.render_at, poses)
    t_real = timed(real.render_at, poses)
    r_ideal = ideal._renderer
    t_naive = timed(lambda p: naive_column_loop(r_ideal, p), poses[:n_peer])
    mx, my = r_ideal.atlas_maps(poses[0])
    t_remap = timed(lambda p: cv2.remap(r_ideal.atlas.gray, mx, my, cv2.INTER_LINEAR), poses)

    sift = cv2.SIFT_create()
    kp = [len(sift.detect(ideal.render_at(p), None)) for p in poses[: min(n, 50)]]
    # pairs 0.3 m apart: views of the target walls, second view stepped back and sideways
    inl = []
    for t in world.targets:
        for side in (-0.5, 0.5):
            a = ideal.render_at((t.x, t.y, t.theta))
            ang = t.theta + math.pi + side
            b = ideal.render_at((t.x + 0.3 * math.cos(ang), t.y + 0.3 * math.sin(ang), t.theta + 0.1 * side))
            inl.append(inliers(a, b, ideal.camera.K))

    res = {
        "frames": n,
        "render_ms_median": float(np.median(t_ideal)),
        "render_ms_p90": float(np.percentile(t_ideal, 90)),
        "realistic_render_ms_median": float(np.median(t_real)),
        "realistic_render_ms_p90": float(np.percentile(t_real, 90)),
        "peer_naive_column_loop_ms_median": float(np.median(t_naive)),
        "peer_single_remap_ms_median": float(np.median(t_remap)),
        "speedup_vs_naive_column_loop": float(np.median(t_naive) / np.median(t_ideal)),
        "ratio_to_single_remap": float(np.median(t_ideal) / np.median(t_remap)),
        "sift_keypoints_median": float(np.median(kp)),
        "sift_keypoints_p10": float(np.percentile(kp, 10)),
        "inliers_0_3m_median": float(np.median(inl)),
        "inliers_0_3m_min": int(np.min(inl)),
        "world": "room",
        "image": "640x480 grayscale",
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=2))
    figures = {k: res[k] for k in ("frames", "render_ms_median", "render_ms_p90", "realistic_render_ms_median",
                                   "peer_naive_column_loop_ms_median", "peer_single_remap_ms_median",
                                   "sift_keypoints_median", "inliers_0_3m_median")}
    write_result("render", command_line("render", argv), figures, headline(
        figure="640x480 grey frame, median", unit="ms", ours=res["render_ms_median"],
        peer_name="per-column loop", peer=res["peer_naive_column_loop_ms_median"], target="ours <= 15 ms"))
    print(f"render 640x480 gray, ideal camera: median {res['render_ms_median']:.2f} ms, "
          f"p90 {res['render_ms_p90']:.2f} ms "
          f"over {n} frames (target <= 15 ms)")
    print(f"realistic camera (tilt + jitter + distortion): median {res['realistic_render_ms_median']:.2f} ms")
    print(f"peer naive per-column loop: {res['peer_naive_column_loop_ms_median']:.1f} ms "
          f"-> ours {res['speedup_vs_naive_column_loop']:.1f}x faster")
    print(f"peer one plain cv2.remap of a full frame: {res['peer_single_remap_ms_median']:.2f} ms "
          f"-> ours costs {res['ratio_to_single_remap']:.1f}x that")
    print(f"SIFT keypoints per random view: median {res['sift_keypoints_median']:.0f}, "
          f"p10 {res['sift_keypoints_p10']:.0f}")
    print(f"SIFT+RANSAC inliers, views 0.3 m apart at the targets: median {res['inliers_0_3m_median']:.0f}, "
          f"min {res['inliers_0_3m_min']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
