"""Greedy coverage of the configuration space (seed slides 26-29).

The configuration space (x, y, theta) is a 3-D grid of 10 cm x 5 degrees over
the estimated free space. At every chosen position the robot takes 12 images
(every 30 degrees, slide 27) and tries every not-yet-found target; each image
covers its single image cover (SIC, `sic.py`) scaled by its distance to the
scene. A position's score is the additional Yes volume its 12 SICs add, where
two overlapping Maybes count as a Yes (slide 28, "minimum fragmentation").
Candidates lie on a random grid and only the angle offsets 0 and 15 degrees
are tried (slide 29); the choice is greedy (no lookahead) with the travel
distance in the denominator, since travelling costs more than imaging
(slide 27).

The search space may also hold the map's unknown reachable cells
(`ConfigGrid.from_room(room, include_unknown=True)`, e.g. a second room seen
only through a doorway), with the images' scene distances reaching through
them (`rays_through_unknown`): a stop that looks into such space then scores
for it, where a grid of the scanned free space alone gives it nothing.

Everything here is a pure function of the grid state; the mission drives it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from service.mission.roommap import RoomMap
from service.mission.sic import MAYBE, YES, SingleImageCover

log = logging.getLogger(__name__)

ANGLE_RES_DEG = 5.0
N_THETA = int(round(360.0 / ANGLE_RES_DEG))
IMAGES_PER_STOP = 12
HEADING_STEP_DEG = 30.0
ANGLE_OFFSETS_DEG = (0.0, 15.0)


def coverage_on_map(grid: ConfigGrid, yes: np.ndarray, room: RoomMap) -> np.ndarray:
    """Per free cell of `room`, the fraction of headings covered Yes, from a coverage state (`yes`, (nx, ny,
    N_THETA)) kept on `grid`; NaN off the grid's free space. The room map may have grown since the grid was
    built (a later scan): the grid is placed into the map by its origin (same resolution)."""
    out = np.full(room.free.shape, np.nan)
    frac = np.where(grid.free, yes.mean(axis=2), np.nan)
    if not math.isclose(grid.resolution_m, room.resolution_m):
        raise ValueError(f"coverage grid at {grid.resolution_m} m and room map at {room.resolution_m} m")
    di = int(round((grid.origin_x_m - room.origin_x_m) / room.resolution_m))
    dj = int(round((grid.origin_y_m - room.origin_y_m) / room.resolution_m))
    nx, ny = frac.shape
    i0, j0 = max(0, -di), max(0, -dj)
    i1, j1 = min(nx, room.free.shape[0] - di), min(ny, room.free.shape[1] - dj)
    if i1 > i0 and j1 > j0:
        out[i0 + di:i1 + di, j0 + dj:j1 + dj] = frac[i0:i1, j0:j1]
    return out


@dataclass(frozen=True)
class ConfigGrid:
    """The (x, y, theta) grid: the room map's free cells times `N_THETA` heading bins.

    Cell (i, j, k) is centred at (origin_x + (i + .5) res, origin_y + (j + .5) res, k * 5 deg).
    """

    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    free: np.ndarray  # (nx, ny) bool

    @classmethod
    def from_room(cls, room: RoomMap, include_unknown: bool = False) -> ConfigGrid:
        """The search space: the map's free cells, and with `include_unknown` also its unknown reachable cells
        (`RoomMap.unknown`, e.g. a second room seen only through the doorway: a target may stand there, and
        a stop whose images look into it covers it although no scan has mapped it yet)."""
        free = room.free.copy()
        if include_unknown and room.unknown is not None:
            free |= room.unknown
        return cls(room.origin_x_m, room.origin_y_m, room.resolution_m, free)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.free.shape[0], self.free.shape[1], N_THETA)

    @property
    def cell_volume(self) -> float:
        """m^2 rad of one cell."""
        return self.resolution_m ** 2 * math.radians(ANGLE_RES_DEG)

    @property
    def free_volume(self) -> float:
        return float(np.count_nonzero(self.free)) * N_THETA * self.cell_volume

    def cell_of(self, x_m: float, y_m: float) -> tuple[int, int]:
        return (int(math.floor((x_m - self.origin_x_m) / self.resolution_m)),
                int(math.floor((y_m - self.origin_y_m) / self.resolution_m)))


@dataclass
class CoverageState:
    """Mutable coverage bookkeeping: Yes cells and Maybe counts over the config grid."""

    grid: ConfigGrid
    yes: np.ndarray  # (nx, ny, N_THETA) bool
    maybe: np.ndarray  # (nx, ny, N_THETA) uint8
    visited_xy: list = field(default_factory=list)
    """(x, y) of the stops imaged so far: a position imaged again gives the same images (no new evidence)."""

    @classmethod
    def empty(cls, grid: ConfigGrid) -> CoverageState:
        return cls(grid, np.zeros(grid.shape, bool), np.zeros(grid.shape, np.uint8))

    def covered_fraction(self) -> float:
        free3 = np.broadcast_to(self.grid.free[:, :, None], self.yes.shape)
        n = np.count_nonzero(free3)
        return float(np.count_nonzero(self.yes & free3)) / n if n else 1.0


@dataclass(frozen=True)
class Stencil:
    """Config-grid cells one image covers, relative to the image's cell: (K, 3) int offsets (di, dj, dk; int8
    when they fit, as 3.5 m at 10 cm does: stencils are most of a mission's memory) and (K,) levels, Maybe or
    Yes."""

    offsets: np.ndarray
    levels: np.ndarray
    _flat: dict = field(default_factory=dict, compare=False, repr=False)

    def flat(self, ny: int, nt: int, k0: int, pad: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The offsets as a grid of `ny` columns sees them, for an image in heading bin `k0`: offsets in the
        flattened (x, y) plane, the same in the plane padded by `pad` cells on every side, absolute heading
        bins, and Yes flags (the others are Maybe). Kept for the last grid width: every candidate stop
        reuses them."""
        key = (ny, nt, k0, pad)
        hit = self._flat.get(key)
        if hit is None:
            di, dj, dk = (self.offsets[:, c].astype(np.int32) for c in range(3))
            hit = (di * ny + dj, di * (ny + 2 * pad) + dj, ((k0 + dk) % nt).astype(np.int8), self.levels == YES)
            self._flat.clear()
            self._flat[key] = hit
        return hit


class StencilCache:
    """SICs precomputed at different scales and orientations (slide 29), keyed by (heading bin, distance bin)."""

    def __init__(self, sic: SingleImageCover, resolution_m: float, dist_ratio: float = 1.12,
                 max_radius_m: float = 3.5):
        self.sic = sic
        self.res = resolution_m
        self.dist_ratio = dist_ratio
        self.max_radius_m = max_radius_m
        self._cache: dict[tuple[int, int], Stencil] = {}

    def get(self, heading_bin: int, dist_m: float) -> Stencil:
        # geometric distance bins (the SIC scales with D, so equal ratios are equal shape errors)
        d = float(np.clip(dist_m, self.sic.min_dist_m, self.sic.max_dist_m))
        db = int(round(math.log(d / self.sic.min_dist_m) / math.log(self.dist_ratio)))
        key = (heading_bin % N_THETA, db)
        st = self._cache.get(key)
        if st is None:
            st = self._build(key[0], self.sic.min_dist_m * self.dist_ratio ** db)
            self._cache[key] = st
        return st

    def _build(self, heading_bin: int, dist_m: float) -> Stencil:
        """Targets T whose image would match this image taken at P (heading phi, scene distance D).

        T = P + (dx_w, dy_w), theta_T = phi + dth. Matching is judged by the
        SIC of T's image evaluated at P: P in T's body frame is R(-theta_T) (-dx_w, -dy_w),
        heading offset -dth (D of P stands in for D of T: the region is local).
        """
        sic = self.sic
        d = float(np.clip(dist_m, sic.min_dist_m, sic.max_dist_m))
        umax, vmax, tmax = sic.extent(MAYBE)
        # a cap on the cover's reach: the measured table was sampled inside rooms of a few metres
        rmax = min(math.hypot(umax, vmax) * d, self.max_radius_m) + self.res
        n = int(math.ceil(rmax / self.res))
        kmax = int(math.ceil(tmax / math.radians(ANGLE_RES_DEG)))
        # cells within the reach (rows in (di, dj) order) x heading offsets (columns): the rotation depends on
        # the heading offset alone, so its sines are taken once per column
        di, dj = (a.ravel() for a in np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij"))
        near = np.hypot(di, dj) * self.res <= self.max_radius_m
        di, dj = di[near][:, None], dj[near][:, None]
        dk = np.arange(-kmax, kmax + 1)[None, :]
        phi = math.radians(heading_bin * ANGLE_RES_DEG)
        dth = np.radians(dk * ANGLE_RES_DEG)
        th_t = phi + dth
        ex, ey = -di * self.res, -dj * self.res
        c, s = np.cos(th_t), np.sin(th_t)
        bx = c * ex + s * ey
        by = -s * ex + c * ey
        lv = sic.level(bx, by, -dth, d)
        keep = lv >= MAYBE
        di, dj, dk = (np.broadcast_to(a, lv.shape)[keep] for a in (di, dj, dk))
        small = np.int8 if max(n, kmax) <= np.iinfo(np.int8).max else np.int32  # a finer grid takes int32
        return Stencil(np.stack([di, dj, dk], axis=1).astype(small), lv[keep].astype(np.int8))


@dataclass(frozen=True)
class StopPlan:
    """The images of one stop: position and the 12 headings (rad, reference frame)."""

    x_m: float
    y_m: float
    headings_rad: tuple[float, ...]
    dists_m: tuple[float, ...]


def rays_through_unknown(room: RoomMap) -> RoomMap:
    """The map as the coverage's rays see it: unknown cells are no obstacle (`RoomMap.occupied` closes them for
    path planning), so an image looking through a doorway into unscanned space has that space's depth, not
    the closure's (the scene distance then reaches the next wall seen, or the grid's edge)."""
    if room.unknown is None:
        return room
    return replace(room, occupied=room.occupied & ~room.unknown)


def stop_plan(room: RoomMap, x_m: float, y_m: float, offset_deg: float) -> StopPlan:
    heads = tuple(math.radians(offset_deg + HEADING_STEP_DEG * k) for k in range(IMAGES_PER_STOP))
    dists = tuple(room.ray_distance(x_m, y_m, h) for h in heads)
    return StopPlan(x_m, y_m, heads, dists)


def _stop_cells(state: CoverageState, cache: StencilCache, plan: StopPlan):
    """Linear indices of cells reached by the stop's SICs, split into Yes and Maybe (with multiplicity)."""
    g = state.grid
    nx, ny, nt = g.shape
    i0, j0 = g.cell_of(plan.x_m, plan.y_m)
    # the free plane padded by the stencils' reach (and by how far the stop stands off the grid): a cell off
    # the grid reads as not free, with no bounds test per cell
    pad = int(math.ceil(cache.max_radius_m / cache.res)) + 1 + max(0, -i0, i0 - nx + 1, -j0, j0 - ny + 1)
    free_pad = np.pad(g.free, pad).ravel()
    base, base_pad = i0 * ny + j0, (i0 + pad) * (ny + 2 * pad) + j0 + pad
    yes_idx, maybe_idx = [], []
    for h, d in zip(plan.headings_rad, plan.dists_m):
        k0 = int(round(math.degrees(h) / ANGLE_RES_DEG)) % nt
        st = cache.get(k0, d)
        if st.offsets.shape[0] == 0:
            continue
        ij_off, ij_pad_off, k_abs, is_yes = st.flat(ny, nt, k0, pad)
        ok = free_pad[base_pad + ij_pad_off]
        lin = (base + ij_off[ok]) * nt + k_abs[ok]
        yes = is_yes[ok]
        yes_idx.append(lin[yes])
        maybe_idx.append(lin[~yes])
    cat = lambda a: np.concatenate(a) if a else np.zeros(0, np.int64)  # noqa: E731
    return cat(yes_idx), cat(maybe_idx)


def _stop_window(yes_idx: np.ndarray, maybe_idx: np.ndarray) -> tuple[slice, np.ndarray] | None:
    """The flattened-grid window a stop reaches, and how often its SICs reach each cell there as Maybe.
    Counting over the window is cheaper than sorting the stop's 50-300 thousand (cell, heading) entries
    (`np.unique`): 2 ms against 30 ms per candidate on a room mission's recorded stops."""
    parts = [a for a in (yes_idx, maybe_idx) if a.size]
    if not parts:
        return None
    lo = min(int(a.min()) for a in parts)
    hi = max(int(a.max()) for a in parts) + 1
    return slice(lo, hi), np.bincount(maybe_idx - lo, minlength=hi - lo)


def stop_gain(state: CoverageState, cache: StencilCache, plan: StopPlan) -> float:
    """Additional Yes volume (m^2 rad) the stop's 12 SICs would add; two Maybes make a Yes (slide 28)."""
    yes_idx, maybe_idx = _stop_cells(state, cache, plan)
    win = _stop_window(yes_idx, maybe_idx)
    if win is None:
        return 0.0
    w, cnt = win
    hit = np.zeros(w.stop - w.start, bool)
    hit[yes_idx - w.start] = True
    hit |= (cnt > 0) & (state.maybe.ravel()[w] + cnt >= 2)
    return int(np.count_nonzero(hit & ~state.yes.ravel()[w])) * state.grid.cell_volume


def apply_stop(state: CoverageState, cache: StencilCache, plan: StopPlan) -> float:
    """Mark the stop's SICs as covered; returns the Yes volume added."""
    state.visited_xy.append((float(plan.x_m), float(plan.y_m)))
    yes_idx, maybe_idx = _stop_cells(state, cache, plan)
    yes = state.yes.reshape(-1)
    maybe = state.maybe.reshape(-1)
    before = int(np.count_nonzero(yes))
    win = _stop_window(yes_idx, maybe_idx)
    if win is not None:
        w, cnt = win
        yes[yes_idx] = True
        local = np.nonzero(cnt)[0]
        seen = local + w.start
        maybe[seen] = np.minimum(255, maybe[seen].astype(int) + cnt[local]).astype(np.uint8)
        yes[seen[maybe[seen] >= 2]] = True
    return (int(np.count_nonzero(yes)) - before) * state.grid.cell_volume


def candidate_positions(room: RoomMap, spacing_m: float, rng: np.random.Generator,
                        max_candidates: int | None = None) -> np.ndarray:
    """(C, 2) free positions on a grid of `spacing_m` with a random offset and jitter (slide 29's random grid),
    at most `max_candidates` of them (a random subset)."""
    xmin, ymin, xmax, ymax = room.bounds
    ox, oy = rng.uniform(0, spacing_m, 2)
    xs = np.arange(xmin + ox, xmax, spacing_m)
    ys = np.arange(ymin + oy, ymax, spacing_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    pts = pts + rng.uniform(-0.25, 0.25, pts.shape) * spacing_m
    keep = np.array([room.is_free(x, y) for x, y in pts], bool)
    pts = pts[keep]
    if max_candidates is not None and pts.shape[0] > max_candidates:
        pts = pts[rng.choice(pts.shape[0], max_candidates, replace=False)]
    return pts


@dataclass(frozen=True)
class Choice:
    """The greedy pick: the stop, its gain (m^2 rad), the travel to it (m) and the utility that won."""

    plan: StopPlan
    gain: float
    travel_m: float
    utility: float
    candidates: int


def choose_next_stop(state: CoverageState, cache: StencilCache, room: RoomMap, candidates: np.ndarray,
                     travel_from: np.ndarray, stop_cost_m: float = 1.0,
                     offsets_deg: tuple[float, ...] = ANGLE_OFFSETS_DEG, min_gain: float = 0.0,
                     ray_room: RoomMap | None = None) -> Choice | None:
    """Greedy choice (no lookahead): maximise gain / (stop_cost_m + travel_m).

    `travel_from` is the (nx, ny) geodesic distance field from the robot's
    position (`RoomMap.geodesic_from`). Returns None when no candidate adds
    more than `min_gain` Yes volume. The images' scene distances come from
    `ray_room` (default `room`; see `rays_through_unknown`).
    """
    ray_room = room if ray_room is None else ray_room
    best: Choice | None = None
    for x, y in np.asarray(candidates, float).reshape(-1, 2):
        i, j = room.cell_of(x, y)
        if not room.inside(i, j):
            continue
        t = float(travel_from[i, j])
        if not math.isfinite(t):
            continue
        for off in offsets_deg:
            plan = stop_plan(ray_room, float(x), float(y), off)
            g = stop_gain(state, cache, plan)
            if g <= min_gain:
                continue
            u = g / (stop_cost_m + t)
            if best is None or u > best.utility:
                best = Choice(plan, g, t, u, len(candidates))
    return best
