"""The room map from the scan's triangulated points (seed slide 25): obstacles, walls, free and unknown space.

Points above the floor and below 2 m are obstacles. Every point was seen along a ray from its camera, so
points the others' rays pass through below their height are phantoms and points behind a confirmed wall
are too far (`ray_consistency`); walls are fitted to the kept points with sequential RANSAC lines and
lengthened across blind stretches; the free space is the star-shaped region bounded by the farthest
evidence around each scan (stopping at the walls, a box's unseen body kept out), minus the occupied cells
dilated by the robot radius. Unknown space (exploration frontiers) is only what the free space reaches
without crossing walls. Pure: tested on synthetic points, measured against simulator truth by
`bench/roommap.py`.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from scipy import ndimage

from service.mission.room_config import FLOOR_MARGIN_M, OBSTACLE_TOP_M, RoomEstimationConfig, RoomEstimationError
from service.mission.roommap import RoomMap, dilate, free_from_occupied

log = logging.getLogger(__name__)


def fit_walls(points_xy: np.ndarray, tol_m: float, min_inliers: int, rng: np.random.Generator,
              max_walls: int = 12, iters: int = 300, max_gap_m: float = 0.8, min_len_m: float = 0.6) -> np.ndarray:
    """Sequential RANSAC line fits -> (W, 4) wall segments spanning their inliers (slide 25).

    Each wall is the longest contiguous run (gaps below `max_gap_m`) of a line's inliers.
    """
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    walls = []
    failures = 0
    remaining = pts
    for _ in range(max_walls):
        n = remaining.shape[0]
        if n < min_inliers:
            break
        best, best_cnt = None, 0
        for _ in range(iters):
            i, j = rng.choice(n, 2, replace=False)
            d = remaining[j] - remaining[i]
            L = math.hypot(*d)
            if L < 0.3:
                continue
            nrm = np.array([-d[1], d[0]]) / L
            dist = np.abs((remaining - remaining[i]) @ nrm)
            cnt = int(np.count_nonzero(dist < tol_m))
            if cnt > best_cnt:
                best, best_cnt = (remaining[i], nrm), cnt
        if best is None or best_cnt < min_inliers:
            break
        p0, nrm = best
        inl = np.abs((remaining - p0) @ nrm) < tol_m
        # a wall is a contiguous run of inliers: points scattered along a line across the room are not
        idx = np.nonzero(inl)[0]
        d = np.array([nrm[1], -nrm[0]])
        s = (remaining[idx] - p0) @ d
        order = np.argsort(s)
        idx, s = idx[order], s[order]
        cuts = np.nonzero(np.diff(s) > max_gap_m)[0]
        runs = np.split(np.arange(idx.size), cuts + 1)
        run = max(runs, key=len)
        sel = idx[run]
        if sel.size < min_inliers or s[run[-1]] - s[run[0]] < min_len_m:
            failures += 1
            if failures > 3:
                break
            # drop this line's scattered inliers from the pool so the search moves on
            remaining = remaining[~inl] if sel.size < min_inliers else np.delete(remaining, sel, axis=0)
            continue
        q = remaining[sel]
        # least-squares refit (total least squares via PCA)
        mu = q.mean(0)
        _, _, vt = np.linalg.svd(q - mu)
        direc = vt[0]
        sq = (q - mu) @ direc
        lo, hi = np.percentile(sq, [1, 99])
        walls.append([*(mu + lo * direc), *(mu + hi * direc)])
        remaining = np.delete(remaining, sel, axis=0)
    return np.asarray(walls, float).reshape(-1, 4)


def _star_inside(q: np.ndarray, origin_xy, gx: np.ndarray, gy: np.ndarray, config: RoomEstimationConfig,
                 walls: np.ndarray | None = None):
    """(nx, ny) cells inside the star-shaped bound of the evidence `q` seen from `origin_xy`, the bound, and
    the ring of cells just behind the bound where it is the evidence itself (a wall: behind it is walled off).

    The bound is the farthest robust evidence per angular bin (90th percentile
    of the ranges), gaps bridged (circularly: by the chord between the
    evidence at the gap's ends with `bound_chords`, else by interpolating the
    range), dips narrower than `shadow_fill_deg` (shadows behind obstacles)
    closed; with `walls` the bound stops at the first wall along each bin.
    """
    sx, sy = origin_xy
    nb = config.angular_bins
    ang = np.arctan2(q[:, 1] - sy, q[:, 0] - sx)
    r = np.hypot(q[:, 0] - sx, q[:, 1] - sy)
    b = ((ang + math.pi) / (2 * math.pi) * nb).astype(int) % nb
    far = np.full(nb, np.nan)
    for k in range(nb):
        rk = r[b == k]
        if rk.size >= 3:
            far[k] = np.percentile(rk, 90)
    good = np.isfinite(far)
    if good.sum() < nb // 4:
        raise RoomEstimationError(f"evidence in only {int(good.sum())} of {nb} directions around ({sx:.2f}, {sy:.2f})")
    idx = np.arange(nb)
    far_seen = far.copy()
    if config.bound_chords:
        far = _bridge_by_chords(far, nb)
    else:
        far = np.interp(idx, np.concatenate([idx[good] - nb, idx[good], idx[good] + nb]),
                        np.concatenate([far[good]] * 3))
    w = max(1, int(round(config.shadow_fill_deg / 360.0 * nb)) // 2)
    ext = np.concatenate([far[-w:], far, far[:w]])
    dil = np.array([ext[k:k + 2 * w + 1].max() for k in range(nb)])
    ext = np.concatenate([dil[-w:], dil, dil[:w]])
    closed = np.array([ext[k:k + 2 * w + 1].min() for k in range(nb)])
    far = np.minimum(np.maximum(far, closed), far + config.shadow_fill_max_m)
    if walls is not None and walls.shape[0]:
        # the bin's edges and centre: the nearest wall any of them meets (a wall seen at grazing angle)
        th = -math.pi + (idx + 0.5) * 2 * math.pi / nb
        hit = np.full(nb, np.inf)
        for dth in (-0.5, 0.0, 0.5):
            hit = np.minimum(hit, _ray_segments_distance((sx, sy), th + dth * 2 * math.pi / nb, walls))
        far = np.minimum(far, hit + 0.5 * config.resolution_m)
    ga = np.arctan2(gy - sy, gx - sx)
    gb = ((ga + math.pi) / (2 * math.pi) * nb).astype(int) % nb
    gr = np.hypot(gx - sx, gy - sy)
    # where the bound is the evidence itself (not bridged, not filled), the space right behind it is walled off
    seen = np.isfinite(far_seen) & (np.abs(np.nan_to_num(far_seen, nan=np.inf) - far) < 2 * config.resolution_m)
    wall_ring = seen[gb] & (gr >= far[gb]) & (gr < far[gb] + 3 * config.resolution_m)
    return gr < far[gb], (r, b, far), wall_ring


def _bridge_by_chords(far: np.ndarray, nb: int) -> np.ndarray:
    """Fill NaN bins of a polar bound with the straight chord between the evidence at the gap's two ends."""
    out = far.copy()
    good = np.nonzero(np.isfinite(far))[0]
    th = -math.pi + (np.arange(nb) + 0.5) * 2 * math.pi / nb
    for a, b in zip(good, np.roll(good, -1)):
        gap = (b - a) % nb
        if gap <= 1:
            continue
        pa = far[a] * np.array([math.cos(th[a]), math.sin(th[a])])
        pb = far[b] * np.array([math.cos(th[b]), math.sin(th[b])])
        d = pb - pa
        for k in range(1, gap):
            m = (a + k) % nb
            u = np.array([math.cos(th[m]), math.sin(th[m])])
            # origin + t u = pa + s d  ->  t
            den = u[0] * d[1] - u[1] * d[0]
            t = (pa[0] * d[1] - pa[1] * d[0]) / den if abs(den) > 1e-12 else np.nan
            lin = far[a] + (far[b] - far[a]) * k / gap
            # a gap wider than half a turn has no chord in front of the origin: interpolate
            out[m] = t if (np.isfinite(t) and t > 0 and gap * 2 < nb) else lin
    return out


def _ray_segments_distance(origin_xy, theta: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(B,) distance from origin along each heading to the first of the (W, 4) segments, inf if none."""
    ox, oy = origin_xy
    ux, uy = np.cos(theta)[:, None], np.sin(theta)[:, None]
    ax, ay = segs[None, :, 0] - ox, segs[None, :, 1] - oy
    dx, dy = segs[None, :, 2] - segs[None, :, 0], segs[None, :, 3] - segs[None, :, 1]
    den = ux * dy - uy * dx
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * dy - ay * dx) / den
        s = (ax * uy - ay * ux) / den
    ok = (np.abs(den) > 1e-12) & (t > 0) & (s >= 0) & (s <= 1)
    return np.where(ok, t, np.inf).min(axis=1)


def ray_consistency(points: np.ndarray, origins: np.ndarray, grid: tuple[float, float, int, int],
                    config: RoomEstimationConfig):
    """Which triangulated points the rays of all the others allow (free-space carving, slide 25).

    Every point (x, y, z) was seen along a straight ray from its camera
    (`origins` (N, 2), at `camera_height_m`), so the space along that ray, up
    to a margin short of the point (its depth noise), is empty at the ray's
    height. Obstacles stand on the floor: a cell with evidence up to a top
    height z_top is contradicted by every ray crossing it below z_top (a
    real box would have stopped the ray; a ray over a low box is no
    contradiction). A cell is consistent while such crossings number at most
    `pass_ratio` per point in it, confirmed (occupied) when it also holds
    `min_points_per_cell` points. A point is kept when its cell is consistent
    and its ray crosses no confirmed cell below that cell's top (a point
    behind a wall is a mis-triangulation).

    Args:
        points: (N, 3) obstacle-band points in the reference frame.
        origins: (N, 2) camera positions they were seen from.
        grid: (xmin, ymin, nx, ny) of the map at `config.resolution_m`.
    Returns:
        ((N,) bool kept, (nx, ny) bool confirmed cells, (nx, ny) int points per cell).
    """
    xmin, ymin, nx, ny = grid
    res = config.resolution_m
    p = np.asarray(points, float).reshape(-1, 3)
    o = np.asarray(origins, float).reshape(-1, 2)
    n = p.shape[0]
    ci = np.clip(((p[:, 0] - xmin) / res).astype(int), 0, nx - 1)
    cj = np.clip(((p[:, 1] - ymin) / res).astype(int), 0, ny - 1)
    cell = ci * ny + cj
    hits = np.bincount(cell, minlength=nx * ny)
    # top of the evidence per cell: a high quantile of its points' heights
    order = np.lexsort((p[:, 2], cell))
    sc = cell[order]
    first = np.searchsorted(sc, np.arange(nx * ny), side="left")
    z_top = np.full(nx * ny, -np.inf)
    has = hits > 0
    k75 = first[has] + np.ceil(config.top_quantile * (hits[has] - 1)).astype(int)
    z_top[has] = p[order[k75], 2]
    # samples along every ray, stopping short of the point
    d = p[:, :2] - o
    r = np.hypot(d[:, 0], d[:, 1])
    stop = r - (config.carve_margin_m + config.carve_margin_per_m * r)
    step = 0.5 * res
    ns = np.maximum(np.floor(stop / step).astype(int), 0)
    ray = np.repeat(np.arange(n), ns)
    k = np.arange(ray.size) - np.repeat(np.cumsum(ns) - ns, ns)
    f = (k + 1) * step / np.maximum(r[ray], 1e-9)
    sx = o[ray, 0] + f * d[ray, 0]
    sy = o[ray, 1] + f * d[ray, 1]
    h = config.camera_height_m + f * (p[ray, 2] - config.camera_height_m)
    si = np.floor((sx - xmin) / res).astype(int)
    sj = np.floor((sy - ymin) / res).astype(int)
    inside = (si >= 0) & (sj >= 0) & (si < nx) & (sj < ny)
    ray, h, scell = ray[inside], h[inside], (si * ny + sj)[inside]
    below = h < z_top[scell] - config.height_tol_m
    # one crossing per (ray, cell)
    key = np.unique(ray[below].astype(np.int64) * (nx * ny) + scell[below])
    crossings = np.bincount(key % (nx * ny), minlength=nx * ny)
    consistent = crossings <= config.pass_ratio * hits
    confirmed = (hits >= config.min_points_per_cell) & consistent
    occluded = np.zeros(n, bool)
    occ_ray = ray[below & confirmed[scell]]
    occluded[occ_ray] = True
    # a lone point (too few for a cell) no ray contradicts still bounds the free space
    kept = consistent[cell] & ~occluded
    return kept, confirmed.reshape(nx, ny), hits.reshape(nx, ny)


def map_from_points(points_w: np.ndarray, start_xy: tuple[float, float], config: RoomEstimationConfig,
                    rng: np.random.Generator | None = None) -> RoomMap:
    """RoomMap from triangulated points (N, 3) in the reference frame, seen from around `start_xy`."""
    return map_from_scans([(start_xy, points_w)], config, rng)


def map_from_scans(scans, config: RoomEstimationConfig, rng: np.random.Generator | None = None,
                   trail_m: np.ndarray | None = None) -> RoomMap:
    """RoomMap from one or more scans [(origin_xy, (N, 3) points in the reference frame)].

    Points with floor < z < 2 m are obstacle evidence (slide 25). With
    `ray_check` the points the other rays contradict are dropped first
    (`ray_consistency`: phantoms in free space, points behind walls) and the
    confirmed cells are the occupied ones; without it, cells with at least
    `min_points_per_cell` points. Walls are fitted to the kept points. The
    free space is the union over scans of the star-shaped region bounded by
    the farthest evidence around each scan's origin (stopping at the fitted
    walls with `clip_at_walls`), minus occupied cells dilated by the robot
    radius, connected to the first origin. Cells outside every star bound and
    without evidence are `unknown` (exploration frontiers); with
    `unknown_reachable_only` only those the free space reaches without
    crossing walls or evidence. `trail_m` (K, 4) segments (x0, y0, x1, y1) the robot drove with its pose
    known (`service.mission.trail`) are free too, except within the robot radius of point evidence: the
    robot has been there, though no scan saw it (a homing through a room no scan mapped), and only points
    take free space back, as in `RoomMap.keeping_free`.
    """
    rng = rng or np.random.default_rng(config.seed)
    qs = []
    for origin, pts in scans:
        p = np.asarray(pts, float).reshape(-1, 3)
        rr = np.hypot(p[:, 0] - origin[0], p[:, 1] - origin[1])
        band = (p[:, 2] > FLOOR_MARGIN_M) & (p[:, 2] < OBSTACLE_TOP_M) & (rr < config.max_range_m)
        qs.append(p[band])
    q = np.concatenate(qs) if qs else np.zeros((0, 3))
    if q.shape[0] < 20:
        raise RoomEstimationError(f"only {q.shape[0]} triangulated points between the floor and 2 m")
    res = config.resolution_m
    margin = 3 * res + config.robot_radius_m
    trail = np.zeros((0, 4)) if trail_m is None else np.asarray(trail_m, float).reshape(-1, 4)
    ext = np.concatenate([q[:, :2], trail[:, :2], trail[:, 2:]])
    xmin, ymin = ext[:, 0].min() - margin, ext[:, 1].min() - margin
    xmax, ymax = ext[:, 0].max() + margin, ext[:, 1].max() + margin
    xmin, ymin = math.floor(xmin / res) * res, math.floor(ymin / res) * res
    nx = int(math.ceil((xmax - xmin) / res))
    ny = int(math.ceil((ymax - ymin) / res))
    rejected = np.zeros((0, 3))
    if config.ray_check:
        origins = np.concatenate([np.broadcast_to(np.asarray(o, float), (qk.shape[0], 2))
                                  for (o, _), qk in zip(scans, qs)])
        kept, occ, _ = ray_consistency(q, origins, (xmin, ymin, nx, ny), config)
        rejected = q[~kept]
        bounds = np.cumsum([0] + [qk.shape[0] for qk in qs])
        qs = [qk[kept[a:b]] for qk, a, b in zip(qs, bounds[:-1], bounds[1:])]
        q = q[kept]
        log.debug("ray check: %d of %d points kept, %d cells confirmed", q.shape[0], kept.size, int(occ.sum()))
        if q.shape[0] < 20:
            raise RoomEstimationError(f"only {q.shape[0]} triangulated points consistent with the others' rays")
    else:
        ii = np.clip(((q[:, 0] - xmin) / res).astype(int), 0, nx - 1)
        jj = np.clip(((q[:, 1] - ymin) / res).astype(int), 0, ny - 1)
        counts = np.zeros((nx, ny), int)
        np.add.at(counts, (ii, jj), 1)
        occ = counts >= config.min_points_per_cell
    walls = fit_walls(q[:, :2], config.wall_ransac_tol_m, config.wall_min_inliers, rng)
    cx = xmin + (np.arange(nx) + 0.5) * res
    cy = ymin + (np.arange(ny) + 0.5) * res
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    inside = np.zeros((nx, ny), bool)
    ring = np.zeros((nx, ny), bool)
    hidden = np.zeros((nx, ny), bool)
    inner_pts = []
    long_walls = walls[np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1]) >= config.clip_wall_min_len_m]
    if config.wall_extend_max_m > 0 and long_walls.shape[0]:
        seen = [(o, _bin_far(qk, o, config.angular_bins)) for (o, _), qk in zip(scans, qs) if qk.shape[0] >= 20]
        long_walls = extend_walls(long_walls, seen, occ, (xmin, ymin), config)
    for (origin, _), qk in zip(scans, qs):
        if qk.shape[0] < 20:
            continue
        clip = long_walls if config.clip_at_walls else None
        ins, (r, b, far), wall_ring = _star_inside(qk, origin, gx, gy, config, clip)
        inside |= ins
        ring |= wall_ring
        # obstacle points: evidence well inside the star bound (not on a wall)
        inner_pts.append(qk[r < far[b] - 0.25, :2])
        if config.occlusion_depth_m > 0:
            hidden |= _behind_obstacles(occ, inner_pts[-1], origin, (xmin, ymin), res, config.occlusion_depth_m)
    occ_plan = occ | ~inside | hidden
    if config.walls_block_free and long_walls.shape[0]:
        occ_plan |= rasterise_segments(long_walls, occ.shape, (xmin, ymin), res)
    # the trail, 4-connected for the free space's flood fill
    passable = trail_cells(trail, occ, (xmin, ymin), res, config.robot_radius_m, grow_cells=1)
    occ_plan &= ~passable
    free = free_from_occupied(occ_plan, res, config.robot_radius_m, (xmin, ymin), tuple(scans[0][0]), passable)
    unknown = ~inside & ~occ & ~passable
    if config.unknown_reachable_only:
        unknown = _reachable_unknown(unknown, free, occ | (ring & ~inside), np.concatenate([walls, long_walls]),
                                     (xmin, ymin), res)
    return RoomMap(walls=walls, obstacle_points=np.concatenate(inner_pts) if inner_pts else np.zeros((0, 2)),
                   free=free, occupied=occ_plan, origin_x_m=xmin, origin_y_m=ymin, resolution_m=res, points=q,
                   unknown=unknown, evidence=occ, rejected_points=rejected)


def _bin_far(q: np.ndarray, origin_xy, nb: int) -> np.ndarray:
    """(nb,) 90th percentile range of the evidence per angular bin around origin_xy, NaN where fewer than 3 points."""
    ang = np.arctan2(q[:, 1] - origin_xy[1], q[:, 0] - origin_xy[0])
    r = np.hypot(q[:, 0] - origin_xy[0], q[:, 1] - origin_xy[1])
    b = ((ang + math.pi) / (2 * math.pi) * nb).astype(int) % nb
    far = np.full(nb, np.nan)
    for k in range(nb):
        rk = r[b == k]
        if rk.size >= 3:
            far[k] = np.percentile(rk, 90)
    return far


def extend_walls(walls: np.ndarray, seen, occ: np.ndarray, grid_origin, config: RoomEstimationConfig) -> np.ndarray:
    """Fitted walls lengthened along their line across blind stretches (a textureless part of the wall).

    Each end moves outwards, at most `wall_extend_max_m`, while no scan saw
    anything clearly beyond the line there (`seen` = [(origin, per-bin far
    range)]): through a doorway the next room is seen, so a door stays open;
    it stops on reaching other evidence (a corner) or leaving the grid.
    """
    res = config.resolution_m
    nx, ny = occ.shape
    near_ev = dilate(occ, 1)
    out = []
    for seg in np.asarray(walls, float).reshape(-1, 4):
        a, b = seg[:2].copy(), seg[2:].copy()
        L = float(np.hypot(*(b - a)))
        u = (b - a) / L
        ends = []
        for p0, d in ((a, -u), (b, u)):
            end = p0
            for t in np.arange(0.5 * res, config.wall_extend_max_m + 1e-9, 0.5 * res):
                p = p0 + t * d
                i, j = int(math.floor((p[0] - grid_origin[0]) / res)), int(math.floor((p[1] - grid_origin[1]) / res))
                if not (0 <= i < nx and 0 <= j < ny):
                    break
                open_beyond = False
                for o, far in seen:
                    nb = far.shape[0]
                    k = int((math.atan2(p[1] - o[1], p[0] - o[0]) + math.pi) / (2 * math.pi) * nb) % nb
                    dp = math.hypot(p[0] - o[0], p[1] - o[1])
                    if np.isfinite(far[k]) and far[k] > dp + 0.3:
                        open_beyond = True
                        break
                if open_beyond:
                    break
                end = p
                if t > 2 * res and near_ev[i, j]:
                    break
            ends.append(end)
        out.append([*ends[0], *ends[1]])
    return np.asarray(out, float).reshape(-1, 4)


def _behind_obstacles(occ: np.ndarray, inner_xy: np.ndarray, origin_xy, grid_origin, res: float,
                      depth_m: float) -> np.ndarray:
    """(nx, ny) cells up to `depth_m` behind confirmed obstacle cells, seen from `origin_xy` (the box's unseen body)."""
    out = np.zeros_like(occ)
    if inner_xy.shape[0] == 0:
        return out
    nx, ny = occ.shape
    ii = np.clip(((inner_xy[:, 0] - grid_origin[0]) / res).astype(int), 0, nx - 1)
    jj = np.clip(((inner_xy[:, 1] - grid_origin[1]) / res).astype(int), 0, ny - 1)
    cells = np.unique(np.stack([ii, jj], 1)[occ[ii, jj]], axis=0)
    if cells.shape[0] == 0:
        return out
    c = np.stack([grid_origin[0] + (cells[:, 0] + 0.5) * res, grid_origin[1] + (cells[:, 1] + 0.5) * res], 1)
    u = c - np.asarray(origin_xy, float)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    for s in np.arange(0.5 * res, depth_m + 1e-9, 0.5 * res):
        p = c + s * u
        a = np.floor((p[:, 0] - grid_origin[0]) / res).astype(int)
        b = np.floor((p[:, 1] - grid_origin[1]) / res).astype(int)
        ok = (a >= 0) & (b >= 0) & (a < nx) & (b < ny)
        out[a[ok], b[ok]] = True
    return out


def rasterise_segments(segs: np.ndarray, shape: tuple[int, int], origin_xy: tuple[float, float],
                       resolution_m: float, extend_m: float = 0.0) -> np.ndarray:
    """(nx, ny) bool: the cells the (W, 4) segments cross, each lengthened by `extend_m` at both ends."""
    nx, ny = shape
    out = np.zeros(shape, bool)
    for x0, y0, x1, y1 in np.asarray(segs, float).reshape(-1, 4):
        L = math.hypot(x1 - x0, y1 - y0)
        if L <= 0:
            continue
        ux, uy = (x1 - x0) / L, (y1 - y0) / L
        t = np.linspace(-extend_m, L + extend_m, max(2, int((L + 2 * extend_m) / (0.25 * resolution_m)) + 1))
        ii = np.floor((x0 + t * ux - origin_xy[0]) / resolution_m).astype(int)
        jj = np.floor((y0 + t * uy - origin_xy[1]) / resolution_m).astype(int)
        ok = (ii >= 0) & (jj >= 0) & (ii < nx) & (jj < ny)
        out[ii[ok], jj[ok]] = True
    return out


def trail_cells(trail_m: np.ndarray, evidence: np.ndarray, origin_xy: tuple[float, float], resolution_m: float,
                robot_radius_m: float, grow_cells: int = 0) -> np.ndarray:
    """(nx, ny) bool: the cells the (K, 4) driven-trail segments cross, grown by `grow_cells`, except within
    the robot radius of the `evidence` cells (points): where the robot's centre has been, as far as the
    points allow (`service.mission.trail`)."""
    cells = dilate(rasterise_segments(trail_m, evidence.shape, origin_xy, resolution_m), grow_cells)
    return cells & ~dilate(evidence, int(math.ceil(robot_radius_m / resolution_m)))


def _reachable_unknown(unknown: np.ndarray, free: np.ndarray, occ: np.ndarray, walls: np.ndarray,
                       origin_xy: tuple[float, float], resolution_m: float) -> np.ndarray:
    """Unknown cells connected to the free space without crossing evidence or fitted walls (4-connected).

    The barrier is the evidence and the walls (lengthened by two cells, so corners close), grown by one
    cell so a sparse wall has no gaps; a doorway (no evidence, no wall across it) stays open.
    """
    barrier = occ | rasterise_segments(walls, occ.shape, origin_xy, resolution_m, extend_m=2 * resolution_m)
    barrier = dilate(barrier, 1)
    lab, _ = ndimage.label(~barrier | free)
    ids = np.unique(lab[free & (lab > 0)])
    return unknown & np.isin(lab, ids[ids > 0])
