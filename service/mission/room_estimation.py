"""Room estimation from twelve stereo pairs around the start pose (seed slides 23-25).

Why (slide 23): the planner needs the space to cover and, for every image,
the distance to the viewed scene that sizes its single image cover. How: at
12 headings 30 degrees apart the robot takes an image, makes a measured
sideways step of `baseline_m` (rotate +90, travel, rotate -90: same heading),
takes a second image, and steps back. Features of the pair are matched,
kept where they lie on the epipolar line of the pair's relative pose, and
triangulated with the odometry's baseline length as scale. A pair whose
images give no rotation is not triangulated with zero rotation (the turns
leave a few degrees, which moves the whole pair's depths: phantom walls) but
with the rotation that best agrees with the other pairs, or dropped.

Points above the floor and below 2 m are obstacles (slide 25). The map is
an occupancy grid with a free-space estimate: every point was seen along a
ray from its camera, so points the others' rays pass through below their
height are phantoms and points behind a confirmed wall are too far
(`ray_consistency`); walls are fitted to the kept points with sequential
RANSAC lines and lengthened across blind stretches; the free space is the
star-shaped region bounded by the farthest evidence around each scan
(stopping at the walls, a box's unseen body kept out), minus the occupied
cells dilated by the robot radius. Unknown space (exploration frontiers) is
only what the free space reaches without crossing walls. Measured against
simulator truth by `bench/roommap.py`.

`map_from_points` is the pure half (tested on synthetic points);
`estimate_room` drives a `MissionContext`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from factors.measurements import NodeKey, RelativePose
from frontend.features import Features, extract, match
from service.mission.roommap import RoomMap, dilate, free_from_occupied

log = logging.getLogger(__name__)

FLOOR_MARGIN_M = 0.05
OBSTACLE_TOP_M = 2.0


class RoomEstimationError(RuntimeError):
    """Room estimation could not produce a usable map (with the reason)."""


@dataclass(frozen=True)
class RoomEstimationConfig:
    n_headings: int = 12
    baseline_m: float = 0.30
    resolution_m: float = 0.10
    robot_radius_m: float = 0.20
    epipolar_tol: float = 4e-3
    """max |distance to the epipolar plane| of a unit ray pair (about pixels / f)."""
    min_points_per_cell: int = 2
    max_range_m: float = 12.0
    min_parallax_rad: float = 0.004
    angular_bins: int = 180
    wall_ransac_tol_m: float = 0.06
    wall_min_inliers: int = 25
    shadow_fill_deg: float = 36.0
    shadow_fill_max_m: float = 3.0
    seed: int = 0
    camera_height_m: float = 0.5
    """height of the camera's centre over the floor (rays start there; `estimate_room` sets the camera's)."""
    ray_check: bool = True
    """drop points the rays of the others contradict (phantoms in free space, points behind walls)."""
    carve_margin_m: float = 0.15
    carve_margin_per_m: float = 0.04
    """a ray proves free space up to this far short of its point: margin + per_m * range (depth noise)."""
    pass_ratio: float = 1.0
    """a cell stays occupied while rays passing below its points' top number at most this many per point."""
    height_tol_m: float = 0.05
    top_quantile: float = 0.9
    """a cell's evidence top: this quantile of its points' heights."""
    bound_chords: bool = True
    """free-space bound across directions without evidence: the straight chord between the evidence at the
    gap's ends (a flat wall) instead of interpolating the range (which bulges through the wall)."""
    clip_at_walls: bool = True
    """the free-space bound never reaches past the first fitted wall along a direction."""
    clip_wall_min_len_m: float = 1.5
    """only walls at least this long clip the bound (a box face fitted as a short wall must not cut its shadow)."""
    unknown_reachable_only: bool = True
    """unknown = only what the free space reaches without crossing walls or evidence (no frontiers behind walls)."""
    wall_extend_max_m: float = 3.0
    """fitted walls are lengthened across blind stretches (nothing seen beyond) by at most this much."""
    occlusion_depth_m: float = 0.5
    """behind an obstacle's seen face this much is kept out of the free space (the box's unseen body)."""
    rescue_rotation: bool = True
    """a pair whose images give no rotation gets it from agreement with the other pairs, or is dropped."""
    rescue_max_deg: float = 5.0
    rescue_step_deg: float = 0.1
    rescue_min_agree: float = 0.5
    rescue_min_points: int = 30

    @classmethod
    def raw(cls, **kw) -> "RoomEstimationConfig":
        """The session-1 map (no ray check, interpolated bound, no wall clipping, unknown behind walls): a peer."""
        return cls(ray_check=False, bound_chords=False, clip_at_walls=False, unknown_reachable_only=False,
                   rescue_rotation=False, occlusion_depth_m=0.0, wall_extend_max_m=0.0, **kw)


@dataclass(frozen=True)
class StereoPair:
    """One pair: keys, images and the triangulated points (M, 3) in the reference frame."""

    key_a: NodeKey
    key_b: NodeKey
    heading_rad: float
    points_w: np.ndarray
    num_matches: int
    num_features_a: int
    image_a: np.ndarray = field(repr=False)
    features_a: Features = field(repr=False)


@dataclass(frozen=True)
class RoomEstimate:
    room: RoomMap
    pairs: tuple[StereoPair, ...]
    images_taken: int
    travel_m: float
    origin_xy: tuple[float, float] = (0.0, 0.0)
    points_w: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)


# ----------------------------------------------------------------- pure geometry
def triangulate_midpoint(rays_a: np.ndarray, rays_b: np.ndarray, R_ab: np.ndarray, t_ab: np.ndarray):
    """Midpoint triangulation of ideal-frame rays.

    Args:
        rays_a, rays_b: (N, 3) unit rays in the ideal camera frames of a and b.
        R_ab: (3, 3) rotation taking b-frame vectors into the a frame.
        t_ab: (3,) centre of b in the a frame.
    Returns:
        ((N, 3) points in the a frame, (N,) parallax angle rad, (N,) depth along ray a).
    """
    da = rays_a
    db = rays_b @ R_ab.T
    w0 = -t_ab[None, :]
    a = np.sum(da * da, 1)
    b = np.sum(da * db, 1)
    c = np.sum(db * db, 1)
    d = np.sum(da * w0, 1)
    e = np.sum(db * w0, 1)
    den = a * c - b * b
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    s = (b * e - c * d) / den
    u = (a * e - b * d) / den
    pa = s[:, None] * da
    pb = t_ab[None, :] + u[:, None] * db
    par = np.arccos(np.clip(np.sum(da * db, 1) / np.sqrt(a * c), -1, 1))
    return 0.5 * (pa + pb), par, s


def ideal_to_body(points_i: np.ndarray, height_m: float, forward_offset_m: float) -> np.ndarray:
    """Inverse of `PinholeCamera.body_to_ideal`: (N, 3) ideal-camera points -> body (x fwd, y left, z up)."""
    p = np.asarray(points_i, float).reshape(-1, 3)
    return np.stack([p[:, 2] + forward_offset_m, -p[:, 0], height_m - p[:, 1]], axis=1)


def body_to_world(points_b: np.ndarray, pose: np.ndarray) -> np.ndarray:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    out = points_b.copy()
    out[:, 0] = x + c * points_b[:, 0] - s * points_b[:, 1]
    out[:, 1] = y + s * points_b[:, 0] + c * points_b[:, 1]
    return out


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


def map_from_scans(scans, config: RoomEstimationConfig, rng: np.random.Generator | None = None) -> RoomMap:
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
    crossing walls or evidence.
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
    xmin, ymin = q[:, 0].min() - margin, q[:, 1].min() - margin
    xmax, ymax = q[:, 0].max() + margin, q[:, 1].max() + margin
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
    free = free_from_occupied(occ_plan, res, config.robot_radius_m, (xmin, ymin), tuple(scans[0][0]))
    unknown = ~inside & ~occ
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


def _reachable_unknown(unknown: np.ndarray, free: np.ndarray, occ: np.ndarray, walls: np.ndarray,
                       origin_xy: tuple[float, float], resolution_m: float) -> np.ndarray:
    """Unknown cells connected to the free space without crossing evidence or fitted walls (4-connected).

    The barrier is the evidence and the walls (lengthened by two cells, so corners close), grown by one
    cell so a sparse wall has no gaps; a doorway (no evidence, no wall across it) stays open.
    """
    from scipy import ndimage

    barrier = occ | rasterise_segments(walls, occ.shape, origin_xy, resolution_m, extend_m=2 * resolution_m)
    barrier = dilate(barrier, 1)
    lab, _ = ndimage.label(~barrier | free)
    ids = np.unique(lab[free & (lab > 0)])
    return unknown & np.isin(lab, ids[ids > 0])


def triangulate_pair(camera, fa: Features, fb: Features, baseline_m: float, config: RoomEstimationConfig,
                     side_sign: float = 1.0):
    """Points (M, 3) in a's BODY frame from a sideways pair (b is `baseline_m` to the left of a).

    The rotation between the two images comes from the images (planar
    relative pose) when it can be estimated, else is taken as zero; the
    baseline direction is the odometry's (left), its length the measured one.
    Matches are kept when they lie on the pair's epipolar plane.
    Returns (points, epipolar matches kept, relative pose or None).
    """
    pts_b, n_keep, rel, _ = _triangulate_pair_full(camera, fa, fb, baseline_m, config, side_sign)
    return pts_b, n_keep, rel


def _triangulate_pair_full(camera, fa: Features, fb: Features, baseline_m: float, config: RoomEstimationConfig,
                           side_sign: float = 1.0):
    """`triangulate_pair` plus the matched rays and whether the image rotation was usable (for a rescue)."""
    m = match(fa, fb, ratio=0.8)
    if len(m) < 8:
        return np.zeros((0, 3)), 0, None, None
    pa, pb = m.points(fa, fb)
    ra = camera.pixels_to_ideal_rays(pa)
    rb = camera.pixels_to_ideal_rays(pb)
    dtheta = 0.0
    bearing = side_sign * math.pi / 2
    rel = None
    usable = False
    try:
        from frontend.target_match import estimate_relpose
        rel = estimate_relpose(ra, rb)
        # "ambiguous" (one wall plane, two near-identical planar motions) still fixes the rotation
        if _usable(rel) and abs(rel.dtheta_rad) < math.radians(10):
            usable = True
            dtheta = float(rel.dtheta_rad)
            if abs(abs(rel.bearing_rad) - math.pi / 2) < math.radians(25):
                bearing = float(rel.bearing_rad)
    except Exception as e:  # the relative pose only refines the rotation; odometry stands in
        log.debug("stereo relpose failed: %s", e)
    pts_b, n_keep = triangulate_rays(ra, rb, dtheta, bearing, baseline_m, camera, config)
    rays = {"ra": ra, "rb": rb, "bearing": bearing, "baseline_m": baseline_m, "rotation_known": usable}
    return pts_b, n_keep, rel, rays


def triangulate_rays(ra: np.ndarray, rb: np.ndarray, dtheta_rad: float, bearing_rad: float, baseline_m: float,
                     camera, config: RoomEstimationConfig):
    """Matched ideal rays of a pair -> ((M, 3) points in a's body frame, epipolar matches kept).

    b's heading is a's plus `dtheta_rad` (CCW), b lies at `bearing_rad` (a's body frame) `baseline_m` away.
    """
    # ideal frame: x right (= -body y), y down, z forward. b's heading = a's + dtheta (CCW about up = -y).
    c, s = math.cos(dtheta_rad), math.sin(dtheta_rad)
    R_ab = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    # body direction of b from a: (cos bearing, sin bearing) -> ideal (x = -by, z = bx)
    t_ab = baseline_m * np.array([-math.sin(bearing_rad), 0.0, math.cos(bearing_rad)])
    # epipolar plane check: ray_a . (t x R ray_b) ~ 0
    rb_a = rb @ R_ab.T
    epi = np.abs(np.sum(ra * np.cross(t_ab / baseline_m, rb_a), 1))
    keep = epi < config.epipolar_tol
    X, par, depth = triangulate_midpoint(ra[keep], rb[keep], R_ab, t_ab)
    ok = (par > config.min_parallax_rad) & (depth > 0.2) & (depth < config.max_range_m)
    return ideal_to_body(X[ok], camera.height_m, camera.forward_offset_m), int(np.count_nonzero(keep))


def rescue_rotation(rays: dict, pose_a: np.ndarray, reference_pts_w: np.ndarray, camera,
                    config: RoomEstimationConfig):
    """The rotation of a pair the images could not give, from agreement with the other pairs' points.

    With the rotation unknown it was taken as zero, but the +90/-90 turns of
    the sideways step leave a few degrees (odometry noise, slide 32); for a
    sideways baseline a yaw error shifts every disparity alike, so the whole
    pair lands too near or too far (the phantom walls of the last session).
    The neighbouring pairs see half of the same scene: the rotation is the one
    (searched over +-`rescue_max_deg`) that puts most of this pair's points on
    cells the others' points occupy. Returns ((M, 3) body-frame points,
    dtheta rad) or None when no rotation agrees well enough (the pair is dropped).
    """
    ref = np.asarray(reference_pts_w, float).reshape(-1, 3)
    ref = ref[(ref[:, 2] > FLOOR_MARGIN_M) & (ref[:, 2] < OBSTACLE_TOP_M)]
    if ref.shape[0] < 50:
        return None
    res = config.resolution_m
    xmin, ymin = ref[:, 0].min() - 1.0, ref[:, 1].min() - 1.0
    nx = int((ref[:, 0].max() + 1.0 - xmin) / res) + 1
    ny = int((ref[:, 1].max() + 1.0 - ymin) / res) + 1
    counts = np.zeros((nx, ny), int)
    np.add.at(counts, (((ref[:, 0] - xmin) / res).astype(int), ((ref[:, 1] - ymin) / res).astype(int)), 1)
    occ = dilate(counts >= config.min_points_per_cell, 1)
    best = (-1, None, 0.0, 0)
    for dth in np.radians(np.arange(-config.rescue_max_deg, config.rescue_max_deg + 1e-9, config.rescue_step_deg)):
        pb, _ = triangulate_rays(rays["ra"], rays["rb"], float(dth), rays["bearing"], rays["baseline_m"], camera,
                                 config)
        if pb.shape[0] == 0:
            continue
        pw = body_to_world(pb, pose_a)
        band = (pw[:, 2] > FLOOR_MARGIN_M) & (pw[:, 2] < OBSTACLE_TOP_M)
        ii = ((pw[band, 0] - xmin) / res).astype(int)
        jj = ((pw[band, 1] - ymin) / res).astype(int)
        ok = (ii >= 0) & (jj >= 0) & (ii < nx) & (jj < ny)
        agree = int(np.count_nonzero(occ[ii[ok], jj[ok]]))
        if agree > best[0]:
            best = (agree, pb, float(dth), int(band.sum()))
    agree, pb, dth, n_band = best
    if pb is None or agree < config.rescue_min_points or agree < config.rescue_min_agree * n_band:
        return None
    return pb, dth


AMBIGUITY_AGREE_RAD = math.radians(0.3)


def alternatives_agree(rel, tol_rad: float = AMBIGUITY_AGREE_RAD) -> bool:
    """An "ambiguous" single-plane estimate whose two solutions agree (dtheta within tol, bearing within 3 tol):
    then either is the motion."""
    alts = (getattr(rel, "diagnostics", None) or {}).get("alternatives")
    if not alts:
        return False
    (b1, d1), (b2, d2) = alts
    return abs(_wrap(d1 - d2)) < tol_rad and abs(_wrap(b1 - b2)) < 3 * tol_rad


def _usable(rel) -> bool:
    """Valid, or "ambiguous" with both plane solutions agreeing (then either is the motion)."""
    if rel is None or int(getattr(rel, "num_inliers", 0)) < 20:
        return False
    if not (math.isfinite(rel.dtheta_rad) and math.isfinite(rel.bearing_rad)):
        return False
    return bool(rel.valid) or alternatives_agree(rel)


HEADING_LINK_SIGMA_FLOOR_RAD = math.radians(0.5)
"""dtheta sigma floor of the links between consecutive heading images (A -> A'), which lie 1-3 cm apart (the
stereo step's return error). Measured (`python bench/heading_links.py`: 105 scan steps per camera over the
three shipped worlds): planar dtheta |error| p68 / p90 / p95 0.24 / 0.85 / 1.11 deg (ideal camera), 0.15 /
0.74 / 1.20 deg (realistic), where the refinement claimed 0.017-0.034 deg (|error| / sigma p90 19-43); the
azimuth shift of a pure rotation (`rotation_between`, exact only at zero baseline) 0.33 / 0.64 / 0.75 deg,
claiming 0.006. A Gaussian with those p90s has sigma 0.45-0.52 deg (p90 / 1.645): 0.5 deg (Huber takes
the heavier tail), still eight times tighter than the odometry of the step (about 4 deg). The room map
is sensitive to this floor through the scan's poses (`bench/roommap.py` scores, room seeds 0-3: phantom
cells 0/0/0/1, long-wall error 0.05-0.08 m at 0.5 deg; at 0.4 deg seed 1 gave 3 phantom cells and 0.10
m). Their bearing (a 2 cm baseline) is never used: in run logs it was 20-120 deg off with claimed sigmas
of 0.1-1.5 deg."""


def _add_relpose(ctx, a: NodeKey, b: NodeKey, rel, use_bearing: bool, dtheta_floor_rad: float = 2e-4) -> None:
    try:
        ctx.add(RelativePose.from_estimate(a, b, rel, use_bearing, 2e-3, dtheta_floor_rad))
    except Exception as e:  # noqa: BLE001 - an unusable measurement is dropped, odometry stands
        log.debug("relative pose %s->%s not added: %s", a, b, e)


def _rotation_only(camera, fa: Features, fb: Features):
    """Relative rotation between two images from the same position (consecutive headings), or None."""
    from frontend.target_match import relpose_between

    try:
        _, rel = relpose_between(camera, fa, fb)
    except Exception as e:  # noqa: BLE001
        log.debug("rotation estimate failed: %s", e)
        return None
    return rel if _usable(rel) else None


# ----------------------------------------------------------------- the mission step
def estimate_room(ctx, config: RoomEstimationConfig | None = None, previous_scans=()) -> RoomEstimate:
    """Drive the 12 stereo pairs (slide 24) and build the RoomMap in the reference frame.

    The context's estimates must already be anchored (reference prior added).
    Every image A is taken at the start position: consecutive A images (30
    degrees apart) give the rotation between headings and the last one closes
    the loop onto the first, so the heading stays consistent around the
    circle; points are placed with the final estimates of the A poses.
    `previous_scans` [(origin_xy, points)] are merged into the map (exploration).
    """
    cfg = config or RoomEstimationConfig()
    cam_h = getattr(ctx.camera, "height_m", None)
    if cam_h is not None and math.isfinite(float(cam_h)):
        cfg = replace(cfg, camera_height_m=float(cam_h))
    step = 2 * math.pi / cfg.n_headings
    pairs: list[StereoPair] = []
    body_pts = []
    pair_rays: list = []
    images = 0
    travel = 0.0
    start_est = ctx.estimate(ctx.pose_key)
    start_xy = (float(start_est[0][0]), float(start_est[0][1])) if start_est else (0.0, 0.0)
    prev = None
    first = None
    for k in range(cfg.n_headings):
        ctx.progress("room-estimation", pair=k + 1, of=cfg.n_headings)
        key_a = ctx.pose_key
        img_a = ctx.capture()
        images += 1
        fa = extract(img_a)
        if prev is not None:
            rel = _rotation_only(ctx.camera, prev[1], fa)
            if rel is not None and abs(_wrap(rel.dtheta_rad - step)) < math.radians(15):
                # the two views are a few cm apart: the full planar motion, so the rotation is not biased
                # (the azimuth shift of a pure rotation is, by the cm of baseline: bench/heading_links.py);
                # its sigma floored at the measured spread, its bearing (a cm baseline) unused
                _add_relpose(ctx, prev[0], key_a, rel, use_bearing=False,
                             dtheta_floor_rad=HEADING_LINK_SIGMA_FLOOR_RAD)
        if first is None:
            first = (key_a, fa)
        prev = (key_a, fa)
        rep1 = ctx.move(math.pi / 2, cfg.baseline_m)
        ctx.move(-math.pi / 2, 0.0)
        key_b = ctx.pose_key
        img_b = ctx.capture()
        images += 1
        travel += abs(rep1.dist_m)
        fb = extract(img_b)
        baseline = rep1.dist_m if rep1.dist_m > 0.05 else 0.0
        pts_b = np.zeros((0, 3))
        n_m = 0
        rays = None
        if baseline > 0:
            pts_b, n_m, rel, rays = _triangulate_pair_full(ctx.camera, fa, fb, baseline, cfg)
            if _usable(rel) and abs(abs(rel.bearing_rad) - math.pi / 2) < math.radians(25):
                _add_relpose(ctx, key_a, key_b, rel, use_bearing=True)
        body_pts.append(pts_b)
        pair_rays.append(rays)
        log.info("stereo pair %d: %d features, %d epipolar matches, %d points", k, len(fa), n_m, pts_b.shape[0])
        # step back and turn to the next heading
        rep2 = ctx.move(-math.pi / 2, rep1.dist_m)
        travel += abs(rep2.dist_m)
        est_a = ctx.estimate(key_a)
        head_a = float(est_a[0][2]) if est_a else k * step
        est_now = ctx.estimate(ctx.pose_key)
        head_now = float(est_now[0][2]) if est_now else head_a - math.pi / 2
        ctx.move(_wrap(head_a + step - head_now), 0.0)
        pairs.append(StereoPair(key_a, key_b, head_a, pts_b, n_m, len(fa), img_a, fa))
    # close the circle: the last heading image against the first
    if prev is not None and first is not None and prev[0] != first[0]:
        rel = _rotation_only(ctx.camera, prev[1], first[1])
        if rel is not None and abs(_wrap(rel.dtheta_rad - step)) < math.radians(25):
            _add_relpose(ctx, prev[0], first[0], rel, use_bearing=False,
                         dtheta_floor_rad=HEADING_LINK_SIGMA_FLOOR_RAD)
    # and the pose the circle ends at against the first image: its heading is then known as well
    if first is not None:
        f_end = extract(ctx.capture())
        images += 1
        rel = _rotation_only(ctx.camera, f_end, first[1])
        if rel is not None and abs(_wrap(rel.dtheta_rad)) < math.radians(45):
            _add_relpose(ctx, ctx.pose_key, first[0], rel, use_bearing=False,
                         dtheta_floor_rad=HEADING_LINK_SIGMA_FLOOR_RAD)
    world_pts = []
    out_pairs = []
    poses_a = []
    for pr in pairs:
        est = ctx.estimate(pr.key_a)
        poses_a.append(np.asarray(est[0], float) if est else np.array([start_xy[0], start_xy[1], pr.heading_rad]))
    if cfg.rescue_rotation:
        body_pts = _rescue_pairs(body_pts, pair_rays, poses_a, ctx.camera, cfg)
    for pr, pb, pose_a in zip(pairs, body_pts, poses_a):
        pw = body_to_world(pb, pose_a) if pb.shape[0] else pb
        world_pts.append(pw)
        out_pairs.append(StereoPair(pr.key_a, pr.key_b, float(pose_a[2]), pw, pr.num_matches, pr.num_features_a,
                                    pr.image_a, pr.features_a))
    pts = np.concatenate(world_pts) if world_pts else np.zeros((0, 3))
    room = map_from_scans(list(previous_scans) + [(start_xy, pts)], cfg)
    return RoomEstimate(room, tuple(out_pairs), images, travel, start_xy, pts)


def _rescue_pairs(body_pts: list, pair_rays: list, poses_a: list, camera, cfg: RoomEstimationConfig) -> list:
    """Pairs without an image rotation: rotation from agreement with the pairs that had one, else dropped."""
    known = [k for k, r in enumerate(pair_rays) if r is not None and r["rotation_known"] and body_pts[k].shape[0]]
    ref = [body_to_world(body_pts[k], poses_a[k]) for k in known]
    out = list(body_pts)
    if not ref:
        return out
    ref_w = np.concatenate(ref)
    for k, r in enumerate(pair_rays):
        if r is None or r["rotation_known"] or body_pts[k].shape[0] == 0:
            continue
        got = rescue_rotation(r, poses_a[k], ref_w, camera, cfg)
        if got is None:
            log.info("stereo pair %d: no image rotation and none agrees with the other pairs: dropped", k)
            out[k] = np.zeros((0, 3))
        else:
            out[k] = got[0]
            log.info("stereo pair %d: rotation %.2f deg from agreement with the other pairs (%d points)", k,
                     math.degrees(got[1]), got[0].shape[0])
    return out


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
