"""Room-map bench (seed slides 23-25): the estimated map against simulator truth.

For every shipped world and seed the room is scanned (12 stereo pairs
around the start pose, `estimate_room` on a fresh simulated robot, ideal
camera, same seed so the same images) and mapped twice: by the first
rules (`RoomEstimationConfig.raw()`: a pair whose images give no rotation is
triangulated with zero rotation, a cell with 2 points is occupied, free space
= interpolated star bound) and by the current default (rotation rescue, ray
check, chord bound, wall clipping, unknown only where reachable). Scored
against the world's geometry (the raw peer's scan is made with the raw
config too: no rotation rescue of pairs whose images give no rotation), in the reference frame (the start pose):

- `wall_err_m_median`: fitted wall end/mid points to the nearest true wall
  (the report's figure; box faces fitted as walls count as errors), and
  `long_wall_err_m_median` for fitted walls of at least 1.5 m;
- `occ_precision`: evidence cells within 0.15 m of a true wall or box face;
  `phantom_cells`: evidence cells inside the room more than 0.30 m from any;
- `occ_recall`: true surface (every 5 cm of walls and box faces, visible from
  the start within 8 m) with evidence within 0.15 m; `obstacles_seen`;
- `free_outside_room`: free cells (robot centre) outside every true room;
  `free_collide`: inside, but closer than robot radius - 0.10 m to a surface;
  `free_in_sim_clearance`: inside, but where the simulator stops the robot
  (closer than the world's `clearance_m`, 0.25 m, to a surface; the map
  plans with a 0.20 m radius); `free_recall`: the start room's true free cells (0.20 m clearance) also free;
- `frontier_wasted`: frontier cells (`RoomMap.frontier_mask`) whose every
  nearby unknown cell lies outside the true rooms (unknown behind a wall);
- `door_open_map_frac` (two_rooms): fraction of seeds whose map has a free
  path through the doorway (0.8 m either side of it);
- `door_open_after_bumps` (two_rooms, on the truth map): three bumps on the
  doorway's post at estimated offsets 0.25, 0.0, -0.25 m from the centre line,
  then is the door passable? Old rule (`mission._mark_blocked`: cells within
  about 0.22 m of 0.15-0.45 m ahead) vs `RoomMap.mark_blocked`.

    python -m bench.roommap --json OUT [--quick] [--worlds room,small] [--seeds N] [--cache DIR]

Figures are medians over seeds (sums for counts are in the per-run rows).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import pickle
import time
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result
from service.mission.local_context import LocalMissionContext
from service.mission.mission import MissionConfig, _Mission
from service.mission.report import truth_from_world, wall_errors_m
from service.mission.room_estimation import RoomEstimationConfig, estimate_room, map_from_scans
from service.mission.roommap import RoomMap, dilate, grid_from_segments
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

log = logging.getLogger("bench.roommap")

OCC_TOL_M = 0.15
PHANTOM_M = 0.30
COLLIDE_SLACK_M = 0.10
VISIBLE_MAX_M = 8.0
SURFACE_STEP_M = 0.05
LONG_WALL_M = 1.5
ROBOT_RADIUS_M = RoomEstimationConfig().robot_radius_m


# ------------------------------------------------------------------ frames
def ref_to_world(ref_wTb, xy: np.ndarray) -> np.ndarray:
    x, y, th = ref_wTb
    c, s = math.cos(th), math.sin(th)
    p = np.asarray(xy, float).reshape(-1, 2)
    return np.stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]], 1)


def world_to_ref(ref_wTb, xy: np.ndarray) -> np.ndarray:
    x, y, th = ref_wTb
    c, s = math.cos(th), math.sin(th)
    p = np.asarray(xy, float).reshape(-1, 2) - [x, y]
    return np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]], 1)


def _cell_centres(room: RoomMap, mask: np.ndarray) -> np.ndarray:
    ii, jj = np.nonzero(mask)
    return np.stack([room.origin_x_m + (ii + 0.5) * room.resolution_m,
                     room.origin_y_m + (jj + 0.5) * room.resolution_m], 1)


def _crosses(p0: np.ndarray, p1: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(N, S) bool: segment p0-p1[n] properly crosses segs[s] ((S, 4))."""
    def orient(ax, ay, bx, by, cx, cy):
        return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    ax, ay = p0[0], p0[1]
    bx, by = p1[:, 0:1], p1[:, 1:2]
    cx, cy, dx, dy = (segs[None, :, k] for k in range(4))
    o1 = orient(ax, ay, bx, by, cx, cy)
    o2 = orient(ax, ay, bx, by, dx, dy)
    o3 = orient(cx, cy, dx, dy, ax, ay)
    o4 = orient(cx, cy, dx, dy, bx, by)
    return (o1 * o2 < -1e-12) & (o3 * o4 < -1e-12)


def visible_surface(world, origin_w) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) samples of walls and box faces visible from origin_w (world frame), (K,) owner index (-1 wall)."""
    segs = np.concatenate([world.wall_segments().reshape(-1, 4), world.obstacle_segments().reshape(-1, 4)])
    n_wall = world.wall_segments().shape[0]
    face_owner = []
    for k, o in enumerate(world.obstacles):
        face_owner += [k] * (len(o.corners()))
    owner_of_seg = np.array([-1] * n_wall + face_owner)
    pts, own = [], []
    for si, (x0, y0, x1, y1) in enumerate(segs):
        L = math.hypot(x1 - x0, y1 - y0)
        t = (np.arange(int(L / SURFACE_STEP_M)) + 0.5) / max(1, int(L / SURFACE_STEP_M))
        p = np.stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)], 1)
        # pull the sample 1 cm towards the origin so its own segment does not occlude it
        v = np.asarray(origin_w) - p
        p = p + 0.01 * v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
        others = np.delete(segs, si, axis=0)
        vis = ~_crosses(np.asarray(origin_w, float), p, others).any(1)
        vis &= np.linalg.norm(v, axis=1) < VISIBLE_MAX_M
        pts.append(p[vis])
        own.append(np.full(int(vis.sum()), owner_of_seg[si]))
    return np.concatenate(pts), np.concatenate(own)


# ------------------------------------------------------------------ scores
def score_map(room: RoomMap, world, ref_wTb) -> dict:
    from scipy import ndimage

    truth = truth_from_world(world, ref_wTb)
    res = room.resolution_m
    out: dict = {}
    werr = wall_errors_m(room.walls, truth.walls)
    out["walls"] = int(room.walls.shape[0])
    out["wall_err_m_median"] = round(float(np.median(werr)), 4) if werr.size else None
    wall_len = np.hypot(room.walls[:, 2] - room.walls[:, 0], room.walls[:, 3] - room.walls[:, 1])
    long_w = room.walls[wall_len >= LONG_WALL_M]
    werr_l = wall_errors_m(long_w, truth.walls)
    out["long_wall_err_m_median"] = round(float(np.median(werr_l)), 4) if werr_l.size else None
    ev = room.evidence if room.evidence is not None else room.occupied
    evw = ref_to_world(ref_wTb, _cell_centres(room, ev))
    d = world.distance_to_nearest(evw) if evw.shape[0] else np.zeros(0)
    out["evidence_cells"] = int(ev.sum())
    out["occ_precision"] = round(float(np.mean(np.abs(d) < OCC_TOL_M) if d.size else 0.0), 4)
    inside_room = world.inside_rooms(evw) if evw.shape[0] else np.zeros(0, bool)
    out["phantom_cells"] = int(np.count_nonzero((d > PHANTOM_M) & inside_room))
    out["obstacle_points"] = int(room.obstacle_points.shape[0])
    if room.obstacle_points.shape[0]:
        dp = world.distance_to_nearest(ref_to_world(ref_wTb, room.obstacle_points))
        out["obstacle_points_phantom_frac"] = round(float(np.mean(dp > PHANTOM_M)), 4)
    else:
        out["obstacle_points_phantom_frac"] = 0.0
    # recall over the visible truth
    origin_w = ref_to_world(ref_wTb, np.zeros((1, 2)))[0]
    surf_w, owner = visible_surface(world, origin_w)
    dist_ev = ndimage.distance_transform_edt(~ev) * res
    sp = world_to_ref(ref_wTb, surf_w)
    si = np.floor((sp[:, 0] - room.origin_x_m) / res).astype(int)
    sj = np.floor((sp[:, 1] - room.origin_y_m) / res).astype(int)
    ok = (si >= 0) & (sj >= 0) & (si < ev.shape[0]) & (sj < ev.shape[1])
    rec = np.zeros(sp.shape[0], bool)
    rec[ok] = dist_ev[si[ok], sj[ok]] < OCC_TOL_M
    out["occ_recall"] = round(float(rec.mean()), 4) if rec.size else None
    seen = [k for k in range(len(world.obstacles)) if np.any(owner == k)]
    out["obstacles_visible"] = len(seen)
    out["obstacles_seen"] = int(sum(1 for k in seen if rec[owner == k].mean() >= 0.3))
    # free space
    fw = ref_to_world(ref_wTb, _cell_centres(room, room.free))
    out["free_cells"] = int(room.free.sum())
    ins = world.inside_rooms(fw)
    df = world.distance_to_nearest(fw)
    out["free_outside_room"] = int(np.count_nonzero(~ins))
    out["free_collide"] = int(np.count_nonzero(ins & (df < ROBOT_RADIUS_M - COLLIDE_SLACK_M)))
    out["free_in_sim_clearance"] = int(np.count_nonzero(ins & (df < world.clearance_m)))
    start_room = next((r for r in world.rooms if world_polygon_contains(r, origin_w)), None)
    g = world.free_space_mask(res, clearance_m=ROBOT_RADIUS_M)
    xs, ys = g.cell_centers()
    gx, gy = np.meshgrid(xs, ys)
    tp = np.stack([gx[g.mask], gy[g.mask]], 1)
    if start_room is not None:
        tp = tp[_in_poly(tp, np.asarray(start_room.points[:-1], float))]
    tr = world_to_ref(ref_wTb, tp)
    out["free_recall"] = round(float(np.mean([room.is_free(x, y) for x, y in tr])), 4) if tr.shape[0] else None
    # frontiers: wasted when every unknown cell they touch lies outside the true rooms (behind a wall)
    fr = room.frontier_mask(ROBOT_RADIUS_M)
    out["frontier_cells"] = int(fr.sum())
    if world.doorways:
        _, _, _, a_w, b_w = _door_frame(world)
        out["door_open_map"] = _passable(room, world_to_ref(ref_wTb, a_w)[0], world_to_ref(ref_wTb, b_w)[0])
    if room.unknown is not None and room.unknown.any():
        uc = _cell_centres(room, room.unknown)
        u_in = np.zeros(room.shape, bool)
        ii, jj = np.nonzero(room.unknown)
        u_in[ii, jj] = world.inside_rooms(ref_to_world(ref_wTb, uc))
        legit = dilate(u_in, int(math.ceil(ROBOT_RADIUS_M / res)) + 2)
        out["frontier_wasted"] = int(np.count_nonzero(fr & ~legit))
    else:
        out["frontier_wasted"] = 0
    return out


def _in_poly(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    x, y = p[:, 0:1], p[:, 1:2]
    a, b = poly, np.roll(poly, -1, axis=0)
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return ((cond & (x < xint)).sum(axis=1) % 2) == 1


def world_polygon_contains(room, xy) -> bool:
    return bool(_in_poly(np.asarray(xy, float).reshape(1, 2), np.asarray(room.points[:-1], float))[0])


# ------------------------------------------------------------- door bumps
def legacy_mark_blocked(room: RoomMap, p, th: float) -> None:
    """`mission._Mission._mark_blocked` as first written (copied): cells near 0.15-0.45 m ahead closed."""
    r = room.resolution_m
    for s in np.arange(0.15, 0.45, r * 0.5):
        cx, cy = p[0] + s * math.cos(th), p[1] + s * math.sin(th)
        i, j = room.cell_of(cx, cy)
        for di in (-2, -1, 0, 1, 2):
            for dj in (-2, -1, 0, 1, 2):
                if room.inside(i + di, j + dj) and di * di + dj * dj <= 5:
                    room.free[i + di, j + dj] = False


def truth_room_map(world, ref_wTb, res: float = 0.10) -> RoomMap:
    truth = truth_from_world(world, ref_wTb)
    allp = np.concatenate([truth.walls[:, :2], truth.walls[:, 2:]])
    b = (allp[:, 0].min() - 0.5, allp[:, 1].min() - 0.5, allp[:, 0].max() + 0.5, allp[:, 1].max() + 0.5)
    return grid_from_segments(truth.walls, truth.obstacles, b, res, ROBOT_RADIUS_M, (0.0, 0.0))


def _door_frame(world):
    """First doorway (world frame): centre, wall direction u, normal n, and points 0.8 m either side."""
    dw = world.doorways[0]
    segs = world.wall_segments().reshape(-1, 4)
    c = np.asarray(dw.center, float)
    # the wall the doorway cuts: the nearest segment's direction
    dseg = [np.hypot(*(c - 0.5 * (s[:2] + s[2:]))) for s in segs]
    s = segs[int(np.argmin(dseg))]
    u = (s[2:] - s[:2]) / np.linalg.norm(s[2:] - s[:2])
    n = np.array([-u[1], u[0]])
    return c, u, n, c - 0.8 * n, c + 0.8 * n


def door_bump_scenario(world, ref_wTb, rule: str) -> dict | None:
    """Three bumps on a door post (estimated positions off the centre line), then: is the door passable?"""
    if not world.doorways:
        return None
    c, u, n, a_w, b_w = _door_frame(world)
    room = truth_room_map(world, ref_wTb)
    th_w = math.atan2(n[1], n[0])
    before = _passable(room, world_to_ref(ref_wTb, a_w)[0], world_to_ref(ref_wTb, b_w)[0])
    for off in (0.25, 0.0, -0.25):
        p_w = c + off * u - 0.25 * n  # where the robot believes it is when the bumper fires
        p = world_to_ref(ref_wTb, p_w)[0]
        th = th_w - ref_wTb[2]
        if rule == "legacy":
            legacy_mark_blocked(room, p, th)
        else:
            room.mark_blocked(float(p[0]), float(p[1]), th, ROBOT_RADIUS_M)
    after = _passable(room, world_to_ref(ref_wTb, a_w)[0], world_to_ref(ref_wTb, b_w)[0])
    return {"door_open_before": before, "door_open_after_bumps": after}


def _passable(room: RoomMap, a, b) -> bool:
    if not (room.is_free(*a) and room.is_free(*b)):
        return False
    dist = room.geodesic_from(*a)
    return bool(np.isfinite(dist[room.cell_of(*b)]))


# ------------------------------------------------------------------ runs
def scan(world, seed: int, cache: Path | None, cfg: RoomEstimationConfig, tag: str):
    """One 12-pair scan at the start pose with `cfg` (the rotation rescue acts while scanning)."""
    path = cache / f"{world.name}_s{seed}_{tag}.pkl" if cache else None
    if path is not None and path.exists():
        return pickle.loads(path.read_bytes())
    sim = SimRobot(world, "ideal", seed=seed)
    ctx = LocalMissionContext(sim)
    m = _Mission(ctx, MissionConfig(seed=seed))
    m.anchor()
    ref_wTb = tuple(float(v) for v in ctx.truth_pose())
    est = estimate_room(ctx, cfg)
    out = {"origin_xy": est.origin_xy, "points_w": est.points_w, "ref_wTb": ref_wTb}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(pickle.dumps(out))
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    return f"{v:.4g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", required=True)
    ap.add_argument("--quick", action="store_true", help="one seed per world")
    ap.add_argument("--worlds", default="room,two_rooms,small")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--cache", default=None, help="directory to keep/reuse the scans (points) in")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    seeds = list(range(1 if a.quick else a.seeds))
    cache = Path(a.cache) if a.cache else None
    peers = {"raw": RoomEstimationConfig.raw(), "ours": RoomEstimationConfig()}
    rows = []
    t_all = time.perf_counter()
    for wname in a.worlds.split(","):
        world = load_world(shipped_world_path(wname))
        for seed in seeds:
            for peer, cfg in peers.items():
                sc = scan(world, seed, cache, cfg, peer)
                t0 = time.process_time()
                room = map_from_scans([(sc["origin_xy"], sc["points_w"])], cfg)
                cpu = time.process_time() - t0
                row = {"world": wname, "seed": seed, "peer": peer, "map_cpu_s": round(cpu, 3),
                       **score_map(room, world, sc["ref_wTb"])}
                rows.append(row)
        for peer, rule in (("raw", "legacy"), ("ours", "ours")):
            db = door_bump_scenario(world, world.start_pose, rule)
            if db is not None:
                rows.append({"world": wname, "seed": None, "peer": peer, "scenario": "door_bumps", **db})
    keys = ["wall_err_m_median", "long_wall_err_m_median", "occ_precision", "phantom_cells", "occ_recall",
            "obstacles_seen", "obstacle_points_phantom_frac", "free_cells", "free_outside_room", "free_collide",
            "free_in_sim_clearance", "free_recall", "frontier_wasted", "map_cpu_s"]
    summary: dict = {}
    for wname in a.worlds.split(","):
        summary[wname] = {}
        for peer in peers:
            rs = [r for r in rows if r["world"] == wname and r["peer"] == peer and "scenario" not in r]
            med = {k: (float(np.median([r[k] for r in rs if r.get(k) is not None]))
                       if any(r.get(k) is not None for r in rs) else None) for k in keys}
            db = next((r for r in rows if r["world"] == wname and r["peer"] == peer and "scenario" in r), None)
            if db is not None:
                med["door_open_after_bumps"] = db["door_open_after_bumps"]
            if any("door_open_map" in r for r in rs):
                med["door_open_map_frac"] = float(np.mean([bool(r["door_open_map"]) for r in rs]))
            summary[wname][peer] = med
    print(f"room map vs simulator truth, medians over seeds {seeds} (raw = the first rules, ours = default)")
    cols = [(w, p) for w in summary for p in peers]
    print(f"{'metric':28s}" + "".join(f"{w[:9] + '/' + p:>16s}" for w, p in cols))
    for k in keys + ["door_open_map_frac", "door_open_after_bumps"]:
        vals = [summary[w][p].get(k) for w, p in cols]
        if all(v is None for v in vals):
            continue
        print(f"{k:28s}" + "".join(f"{_fmt(v):>16s}" for v in vals))
    for wname, per in summary.items():
        r, o = per["raw"], per["ours"]
        if r["map_cpu_s"]:
            print(f"{wname}: map CPU ours/raw = {o['map_cpu_s'] / max(r['map_cpu_s'], 1e-9):.2f}")
    out = {"seeds": seeds, "summary": summary, "rows": rows, "wall_s": round(time.perf_counter() - t_all, 1)}
    Path(a.json).write_text(json.dumps(out, indent=1))
    figures = {}
    for wname, per in summary.items():
        for peer in peers:
            for k in ("phantom_cells", "free_outside_room", "frontier_wasted", "occ_precision",
                      "long_wall_err_m_median"):
                figures[f"{wname}_{peer}_{k}"] = per[peer].get(k)
    total = {peer: sum(per[peer].get("phantom_cells") or 0 for per in summary.values()) for peer in peers}
    write_result("roommap", command_line("roommap", argv), figures, headline(
        figure="phantom obstacle cells, summed over worlds (seed medians)", unit="", ours=total["ours"],
        peer_name="unfiltered rules", peer=total["raw"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
