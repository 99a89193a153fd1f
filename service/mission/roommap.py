"""The estimated room (seed slides 23-25): walls, obstacles and the free space the planner works in.

`RoomMap` is what room estimation produces and what coverage, the baselines
and the report consume. All coordinates are in the reference frame (the world
frame of the estimates, see `mission.py`), metres. The free-space grid is a
boolean occupancy grid: `free[i, j]` is True when the cell centred at
`(origin_x_m + (i + 0.5) * resolution_m, origin_y_m + (j + 0.5) * resolution_m)`
is believed free for the robot's centre (already shrunk by the robot radius).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from visnav.errors import VisnavError

log = logging.getLogger(__name__)

EDGE_CELL_WEIGHT = 3.0
"""Path planning: a step into a free cell next to a non-free one costs this many times its length, so paths keep
one cell (0.1 m) more off obstacles where there is room (the planning radius is bare: a driver stopping earlier
bumps)."""


class RoomMapError(VisnavError, ValueError):
    """A room map is malformed or a query falls outside it."""


@dataclass(frozen=True)
class RoomMap:
    """Walls, obstacles and free space of the room, in the reference frame.

    Attributes:
        walls: (W, 4) wall segments (x0, y0, x1, y1), metres.
        obstacle_points: (N, 2) triangulated points between the floor and 2 m, metres.
        free: (nx, ny) bool grid, True = the robot's centre can be there.
        occupied: (nx, ny) bool grid, True = wall or obstacle evidence in the cell.
        origin_x_m, origin_y_m: corner of cell (0, 0).
        resolution_m: cell size.
        points: (M, 3) all triangulated points (x, y, z), for the report.
    """

    walls: np.ndarray
    obstacle_points: np.ndarray
    free: np.ndarray
    occupied: np.ndarray
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    points: np.ndarray
    unknown: np.ndarray | None = None
    """(nx, ny) bool: neither free nor seen, and reachable from the free space without crossing walls or
    obstacle evidence (exploration frontiers; space behind a wall is not unknown, it is outside)."""
    evidence: np.ndarray | None = None
    """(nx, ny) bool: cells confirmed occupied by triangulated points (walls, obstacles), without the
    outside-the-bound closure that `occupied` adds for planning."""
    rejected_points: np.ndarray | None = None
    """(R, 3) triangulated points dropped as inconsistent with the rays of the others (phantoms, too far)."""
    futile_bumps_m: list[tuple[float, float]] = field(default_factory=list, compare=False)
    """Contact points (x, y) of bumps that closed no cell (`mark_blocked`): a start off the free space never
    joins it by a hop past one (`plan_path`)."""
    closed_passages: list[np.ndarray] = field(default_factory=list, compare=False)
    """(N, 2) cell indices of each passage closed although the free space split (`mark_blocked`'s
    `split_ok`), oldest first: reopened when the robot turns out to stand beyond one (`reopen_passage`)."""

    def __post_init__(self) -> None:
        if self.free.ndim != 2 or self.free.shape != self.occupied.shape:
            raise RoomMapError(f"free {self.free.shape} and occupied {self.occupied.shape} must be equal 2-D grids")
        if not self.resolution_m > 0:
            raise RoomMapError(f"resolution_m must be > 0, got {self.resolution_m}")

    # ---------------------------------------------------------------- geometry
    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.free.shape)  # type: ignore[return-value]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid, metres."""
        nx, ny = self.shape
        return (self.origin_x_m, self.origin_y_m,
                self.origin_x_m + nx * self.resolution_m, self.origin_y_m + ny * self.resolution_m)

    def cell_of(self, x_m: float, y_m: float) -> tuple[int, int]:
        return (int(math.floor((x_m - self.origin_x_m) / self.resolution_m)),
                int(math.floor((y_m - self.origin_y_m) / self.resolution_m)))

    def centre_of(self, i: int, j: int) -> tuple[float, float]:
        return (self.origin_x_m + (i + 0.5) * self.resolution_m, self.origin_y_m + (j + 0.5) * self.resolution_m)

    def inside(self, i: int, j: int) -> bool:
        nx, ny = self.shape
        return 0 <= i < nx and 0 <= j < ny

    def is_free(self, x_m: float, y_m: float) -> bool:
        i, j = self.cell_of(x_m, y_m)
        return self.inside(i, j) and bool(self.free[i, j])

    def free_centres(self) -> np.ndarray:
        """(F, 2) centres of the free cells."""
        ii, jj = np.nonzero(self.free)
        return np.stack([self.origin_x_m + (ii + 0.5) * self.resolution_m,
                         self.origin_y_m + (jj + 0.5) * self.resolution_m], axis=1)

    def nearest_free(self, x_m: float, y_m: float) -> tuple[float, float]:
        c = self.free_centres()
        if c.shape[0] == 0:
            raise RoomMapError("the room map has no free cell")
        k = int(np.argmin(np.hypot(c[:, 0] - x_m, c[:, 1] - y_m)))
        return float(c[k, 0]), float(c[k, 1])

    def ray_distance(self, x_m: float, y_m: float, theta_rad: float, max_m: float = 20.0) -> float:
        """Distance from (x, y) along heading theta to the first occupied cell (or the grid edge), metres."""
        step = self.resolution_m * 0.5
        n = int(max_m / step)
        s = np.arange(1, n + 1) * step
        xs = x_m + s * math.cos(theta_rad)
        ys = y_m + s * math.sin(theta_rad)
        ii = np.floor((xs - self.origin_x_m) / self.resolution_m).astype(int)
        jj = np.floor((ys - self.origin_y_m) / self.resolution_m).astype(int)
        nx, ny = self.shape
        out = (ii < 0) | (jj < 0) | (ii >= nx) | (jj >= ny)
        hit = out.copy()
        ok = ~out
        hit[ok] = self.occupied[ii[ok], jj[ok]]
        k = np.argmax(hit) if hit.any() else n - 1
        return float(s[k])

    # --------------------------------------------------------- map updates
    def keeping_free(self, earlier: RoomMap, robot_radius_m: float) -> RoomMap:
        """This map (rebuilt from every scan) with the free cells of the `earlier` one it replaces kept free,
        except within the robot radius of this map's point evidence. A rebuild may only take free space
        back where points now stand: a frontier scan in `three_rooms`' first room fitted a wall line across
        its only door, and the two rooms beyond, scanned and driven through before, lost every free cell.
        No cell the earlier map's bumps had closed comes back this way (the rebuild itself knows no bumps)."""
        if earlier.resolution_m != self.resolution_m:
            raise RoomMapError(f"resolutions differ: {earlier.resolution_m} and {self.resolution_m} m")
        di = int(round((earlier.origin_x_m - self.origin_x_m) / self.resolution_m))
        dj = int(round((earlier.origin_y_m - self.origin_y_m) / self.resolution_m))
        (nx, ny), (ex, ey) = self.shape, earlier.shape
        kept = np.zeros_like(self.free)
        a0, b0 = max(0, di), max(0, dj)
        a1, b1 = min(nx, di + ex), min(ny, dj + ey)
        if a1 > a0 and b1 > b0:
            kept[a0:a1, b0:b1] = earlier.free[a0 - di:a1 - di, b0 - dj:b1 - dj]
        evidence = self.evidence if self.evidence is not None else self.occupied
        kept &= ~dilate(evidence, int(math.ceil(robot_radius_m / self.resolution_m)))
        free = self.free | kept
        return replace(self, free=free, occupied=self.occupied & ~kept,
                       unknown=None if self.unknown is None else self.unknown & ~free)

    def frontier_mask(self, robot_radius_m: float = 0.20) -> np.ndarray:
        """(nx, ny) free cells next to unknown space (exploration frontiers), False everywhere without `unknown`.

        A free cell lies `robot_radius_m` off the evidence that bounds it, so "next to" means within the robot
        radius plus two cells (the rule `mission.py` uses). Unknown space behind walls is not `unknown` (see the
        field), so free cells along walls are no frontier.
        """
        if self.unknown is None:
            return np.zeros(self.shape, bool)
        return self.free & dilate(self.unknown, int(math.ceil(robot_radius_m / self.resolution_m)) + 2)

    def mark_blocked(self, x_m: float, y_m: float, heading_rad: float, robot_radius_m: float = 0.20,
                     min_component_cells: int = 4, split_ok: bool = False,
                     keep_xy: tuple[float, float] | None = None) -> int:
        """The robot at (x, y) bumped into something the map does not have, driving along `heading_rad`.

        The contact is about one robot radius ahead of the centre; robot-centre cells within the robot
        radius of it are no longer free (in place, like the planner's other updates), and the contact cell
        becomes occupied. The update never splits the free space: when closing the disc would cut a part of
        the robot's free component off (a bumped door post must not shut the door), only the disc's cells that
        do not are closed, nearest the contact first (the passage narrows, the next path keeps off the post).
        A bump that closes nothing is remembered (`futile_bumps_m`): a start off the free space never joins it
        by a hop past one (`plan_path`). With `split_ok` (the robot found no way past this contact, twice) the
        whole disc is closed even when the free space splits, and becomes wall evidence, so that no start
        hop crosses it either, unless it would cut the robot off from `keep_xy` (the frame's origin, where the
        room scan stood: the robot came from there, so a way back exists, and a passage that is the map's only
        way is a real one whose estimate is off). Returns the number of cells closed.
        """
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        ahead_m = robot_radius_m + 0.5 * self.resolution_m
        cx, cy = x_m + ahead_m * c, y_m + ahead_m * s
        ci, cj = self.cell_of(cx, cy)
        ri, rj = self.cell_of(x_m, y_m)
        nx, ny = self.shape
        ii, jj = np.ogrid[:nx, :ny]
        gx = self.origin_x_m + (ii + 0.5) * self.resolution_m
        gy = self.origin_y_m + (jj + 0.5) * self.resolution_m
        d2 = (gx - cx) ** 2 + (gy - cy) ** 2
        cand = (d2 <= robot_radius_m ** 2) & self.free
        if self.inside(ri, rj):
            cand[ri, rj] = False  # the robot stands there
        closed = 0
        if cand.any() and split_ok and keep_xy is not None and self._cuts_off((x_m, y_m), keep_xy, cand):
            log.info("the passage at (%.2f, %.2f) is the map's only way back to (%.2f, %.2f): kept open",
                     x_m, y_m, *keep_xy)
            split_ok = False
        if cand.any() and split_ok:
            self.free[cand] = False
            closed = int(cand.sum())
            if self.evidence is not None:
                self.evidence[cand] = True
            self.closed_passages.append(np.argwhere(cand))
        elif cand.any() and not _splits(self.free, cand, min_component_cells):
            self.free[cand] = False
            closed = int(cand.sum())
        elif cand.any():
            # the whole disc would cut the free space: close what does not, nearest the contact first, so the
            # next path keeps off the bumped post but the passage stays open
            ii_c, jj_c = np.nonzero(cand)
            for k in np.argsort(d2[ii_c, jj_c]):
                one = np.zeros_like(self.free)
                one[ii_c[k], jj_c[k]] = True
                if not _splits(self.free, one, min_component_cells):
                    self.free[ii_c[k], jj_c[k]] = False
                    closed += 1
        if closed == 0:
            # nothing changed, so the next plan would take the same leg into the same contact
            self.futile_bumps_m.append((cx, cy))
        if self.inside(ci, cj) and not self.free[ci, cj]:
            self.occupied[ci, cj] = True
        log.info("bump at (%.2f, %.2f) heading %.0f deg: %d free cells closed", x_m, y_m, math.degrees(heading_rad),
                 closed)
        return closed

    def reopen_passage(self, start_xy: tuple[float, float], keep_xy: tuple[float, float]) -> int:
        """No path leads from `start_xy` (where the robot stands) back to `keep_xy` (the frame's origin,
        where the room scan stood), yet the robot came from there: a homing took it through a passage the map
        had closed (`closed_passages`; `cluttered`: the robot homed onto a target beyond one, and every later
        drive had no path). Reopen the newest closed passage whose cells give that path again (free, no wall
        evidence). Returns the number of cells reopened, 0 when the way back is open or none gives it."""
        if self.plan_path(start_xy, keep_xy) is not None:
            return 0
        for k in range(len(self.closed_passages) - 1, -1, -1):
            ij = self.closed_passages[k]
            cells = ij[~self.free[ij[:, 0], ij[:, 1]]]
            if not len(cells):
                continue
            was_evidence = self.evidence[cells[:, 0], cells[:, 1]].copy() if self.evidence is not None else None
            self.free[cells[:, 0], cells[:, 1]] = True
            if self.evidence is not None:
                self.evidence[cells[:, 0], cells[:, 1]] = False
            if self.plan_path(start_xy, keep_xy) is not None:
                del self.closed_passages[k]
                return int(len(cells))
            self.free[cells[:, 0], cells[:, 1]] = False
            if was_evidence is not None:
                self.evidence[cells[:, 0], cells[:, 1]] = was_evidence
        return 0

    def _cuts_off(self, a_xy: tuple[float, float], b_xy: tuple[float, float], close: np.ndarray) -> bool:
        """True when a and b (each from its `join_cell`) share a free component now and would not once the
        cells `close` are closed (8-connected, as the planner moves)."""
        ca, cb = self.join_cell(*a_xy), self.join_cell(*b_xy)
        if ca is None or cb is None:
            return False
        before, _ = _free_components(self.free)
        if before[ca] != before[cb]:
            return False
        after, _ = _free_components(self.free & ~close)
        return bool(after[ca] == 0 or after[cb] == 0 or after[ca] != after[cb])

    # ------------------------------------------------------------ path planning
    def join_cell(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        """The free cell a robot at (x, y) starts its paths from: its own, else the nearest one whose straight
        hop crosses no wall evidence and passes no futile bump (`plan_path`'s rule); None when none does."""
        i, j = self.cell_of(x_m, y_m)
        if self.inside(i, j) and self.free[i, j]:
            return i, j
        ii, jj = np.nonzero(self.free)
        if ii.size == 0:
            return None
        c = self.free_centres()  # the same cells, in the same order
        k = self._join_cell((x_m, y_m), c[:, 0], c[:, 1], np.hypot(c[:, 0] - x_m, c[:, 1] - y_m))
        return None if k is None else (int(ii[k]), int(jj[k]))

    def geodesic_from(self, x_m: float, y_m: float, cell_weight: np.ndarray | None = None,
                      robot: bool = False) -> np.ndarray:
        """(nx, ny) shortest 8-connected path length over free cells from (x, y), inf where unreachable.

        `cell_weight` (nx, ny) >= 1 multiplies the length of a step into a cell (path planning: cells at the
        edge of the free space cost more); default: plain metres. Off the free space the field starts at the
        nearest free cell, or with `robot` (the robot's own position) at its `join_cell`, so that what the
        field calls reachable `plan_path` can drive to (all inf when no hop is clear).
        """
        nx, ny = self.shape
        dist = np.full((nx, ny), np.inf)
        i0, j0 = self.cell_of(x_m, y_m)
        if not self.inside(i0, j0) or not self.free[i0, j0]:
            if robot:
                start = self.join_cell(x_m, y_m)
                if start is None:
                    return dist
                i0, j0 = start
            else:
                fx, fy = self.nearest_free(x_m, y_m)
                i0, j0 = self.cell_of(fx, fy)
        return _grid_dijkstra(self.free, (i0, j0), self.resolution_m, cell_weight)

    def plan_path(self, start_xy: tuple[float, float], goal_xy: tuple[float, float],
                  max_start_gap_m: float = 1.0) -> list[tuple[float, float]] | None:
        """Waypoints from start to goal over free cells (shortened by line of sight), or None if unreachable.

        A start off the goal's free component joins it at the nearest cell that reaches the goal, when that
        is within `max_start_gap_m` or is the nearest free cell at all (two_rooms: a robot homed onto a
        target stood on 3 cells the bumps had cut off, and "no path" ended a navigation). A goal off the
        free space is replaced by its `join_cell`, the nearest free cell on its side of any wall evidence
        (the path then ends there; None when there is none): the plain nearest free cell of a target near
        a divider lay across it, and the homing from there saw nothing of the target. A goal on wall
        evidence itself has no side: its nearest free cell."""
        gx, gy = goal_xy
        if not self.is_free(gx, gy):
            gi, gj = self.cell_of(gx, gy)
            if self.evidence is not None and self.inside(gi, gj) and self.evidence[gi, gj]:
                gx, gy = self.nearest_free(gx, gy)
            else:
                cell = self.join_cell(gx, gy)
                if cell is None:
                    return None
                gx, gy = self.centre_of(*cell)
        # distance-to-goal field, then descend it from the start; cells on the edge of the free space lie at the
        # bare planning radius from an obstacle, where a driver that stops a little earlier bumps (two_rooms: the
        # same door post, again and again): they cost EDGE_CELL_WEIGHT times their length
        edge = self.edge_cells()
        dist = self.geodesic_from(gx, gy, np.where(edge, EDGE_CELL_WEIGHT, 1.0))
        i, j = self.cell_of(*start_xy)
        if not self.inside(i, j) or not np.isfinite(dist[i, j]):
            # the robot is off the goal's free component (on a cell the planning radius or a bump closed, or
            # on a sliver the bumps cut off): start from the nearest cell that reaches the goal, if near
            ii, jj = np.nonzero(np.isfinite(dist))
            if ii.size == 0:
                return None
            cx = self.origin_x_m + (ii + 0.5) * self.resolution_m
            cy = self.origin_y_m + (jj + 0.5) * self.resolution_m
            d = np.hypot(cx - start_xy[0], cy - start_xy[1])
            k = self._join_cell(start_xy, cx, cy, d)
            if k is None:
                return None  # every near join crosses wall evidence or a futile bump
            if d[k] > max_start_gap_m and (self.cell_of(*self.nearest_free(*start_xy)) != (int(ii[k]), int(jj[k]))):
                return None  # far from the goal's component and nearer to another one
            i, j = int(ii[k]), int(jj[k])
        cells = [(i, j)]
        nx, ny = self.shape
        guard = nx * ny
        while dist[i, j] > 0 and guard > 0:
            guard -= 1
            best = None
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if (di or dj) and 0 <= a < nx and 0 <= b < ny and dist[a, b] < dist[i, j]:
                        if best is None or dist[a, b] < dist[best]:
                            best = (a, b)
            if best is None:
                break
            i, j = best
            cells.append(best)
        pts = [start_xy] + [self.centre_of(a, b) for a, b in cells[1:-1]] + [(gx, gy)]
        return self._shortcut(pts, edge)

    def _join_cell(self, start_xy: tuple[float, float], cx: np.ndarray, cy: np.ndarray, d: np.ndarray,
                   candidates: int = 200) -> int | None:
        """Index of the nearest of the cells (cx, cy) (distances `d` from the start) whose straight hop from the
        start crosses no wall evidence and passes no futile bump's contact (`mark_blocked`): a hop into the
        same wall again would end in the same bump."""
        for k in np.argsort(d, kind="stable")[:candidates]:
            if self.hop_clear(start_xy, (float(cx[k]), float(cy[k]))):
                return int(k)
        return None

    def hop_clear(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        """A hop from a to b passes no futile bump's contact on its way (a hop that only leaves a contact the
        robot stands next to is clear: it leads away from the bump) and crosses no wall evidence."""
        ax, ay = a
        vx, vy = b[0] - ax, b[1] - ay
        length = math.hypot(vx, vy)
        for bx, by in self.futile_bumps_m:
            t = 0.0 if length == 0 else max(0.0, min(1.0, ((bx - ax) * vx + (by - ay) * vy) / length ** 2))
            if t > 0.0 and math.hypot(ax + t * vx - bx, ay + t * vy - by) < self.resolution_m * 1.5:
                return False
        if self.evidence is None:
            return True
        for t in np.linspace(0.0, 1.0, max(2, int(length / (self.resolution_m * 0.5)) + 1)):
            i, j = self.cell_of(ax + t * vx, ay + t * vy)
            if self.inside(i, j) and self.evidence[i, j]:
                return False
        return True

    def edge_cells(self) -> np.ndarray:
        """Free cells with a non-free 8-neighbour (or on the grid border)."""
        blocked = np.pad(~self.free, 1, constant_values=True)
        return self.free & dilate(blocked, 1)[1:-1, 1:-1]

    def segment_free(self, a: tuple[float, float], b: tuple[float, float], avoid: np.ndarray | None = None,
                     end_margin_m: float = 0.0) -> bool:
        """Every point of the segment a-b on a free cell; with `avoid`, also off those cells except within
        `end_margin_m` of either end."""
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        n = max(2, int(length / (self.resolution_m * 0.5)) + 1)
        for t in np.linspace(0.0, 1.0, n)[1:-1]:
            x, y = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
            if not self.is_free(x, y):
                return False
            if avoid is not None and min(t, 1.0 - t) * length > end_margin_m:
                i, j = self.cell_of(x, y)
                if avoid[i, j]:
                    return False
        return True

    def _shortcut(self, pts: list[tuple[float, float]], edge: np.ndarray) -> list[tuple[float, float]]:
        """Line-of-sight shortening that keeps off the edge cells (but may start or end on one)."""
        out = [pts[0]]
        k = 0
        while k < len(pts) - 1:
            nxt = len(pts) - 1
            while nxt > k + 1 and not self.segment_free(pts[k], pts[nxt], edge, 1.5 * self.resolution_m):
                nxt -= 1
            out.append(pts[nxt])
            k = nxt
        return out


def _free_components(free: np.ndarray) -> tuple[np.ndarray, int]:
    """(labels, count) of the free space's 8-connected components (as the path planner moves); 0 off it."""
    from scipy import ndimage

    return ndimage.label(free, structure=np.ones((3, 3), bool))


def _splits(free: np.ndarray, close: np.ndarray, min_component_cells: int) -> bool:
    """True when removing `close` from `free` splits a free component into two parts of at least
    `min_component_cells` cells each (8-connected, as the path planner moves)."""
    before, _ = _free_components(free)
    after, n_after = _free_components(free & ~close)
    if n_after == 0:
        return False
    sizes = np.bincount(after.ravel(), minlength=n_after + 1)
    big = np.nonzero(sizes[1:] >= min_component_cells)[0] + 1
    parents = before[np.isin(after, big)]
    comps = after[np.isin(after, big)]
    # two big components of the new free space that were one before = a split
    seen: dict[int, int] = {}
    for par, com in set(zip(parents.tolist(), comps.tolist())):
        if par in seen and seen[par] != com:
            return True
        seen[par] = com
    return False


def path_length_m(path: list[tuple[float, float]]) -> float:
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(path[:-1], path[1:])))


def grid_from_segments(walls: np.ndarray, obstacles: list[np.ndarray], bounds: tuple[float, float, float, float],
                       resolution_m: float, robot_radius_m: float, inside_xy: tuple[float, float]) -> RoomMap:
    """A RoomMap rasterised from wall segments and obstacle polygons (truth maps for tests and the report).

    `obstacles` is a list of (K, 2) polygon vertex arrays; free space is the
    connected component containing `inside_xy` after dilating the occupied
    cells by the robot radius.
    """
    xmin, ymin, xmax, ymax = bounds
    nx = int(math.ceil((xmax - xmin) / resolution_m))
    ny = int(math.ceil((ymax - ymin) / resolution_m))
    occ = np.zeros((nx, ny), bool)
    walls = np.asarray(walls, float).reshape(-1, 4)
    for x0, y0, x1, y1 in walls:
        n = max(2, int(math.hypot(x1 - x0, y1 - y0) / (resolution_m * 0.25)) + 1)
        t = np.linspace(0, 1, n)
        ii = np.floor((x0 + t * (x1 - x0) - xmin) / resolution_m).astype(int)
        jj = np.floor((y0 + t * (y1 - y0) - ymin) / resolution_m).astype(int)
        ok = (ii >= 0) & (jj >= 0) & (ii < nx) & (jj < ny)
        occ[ii[ok], jj[ok]] = True
    cx = xmin + (np.arange(nx) + 0.5) * resolution_m
    cy = ymin + (np.arange(ny) + 0.5) * resolution_m
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    for poly in obstacles:
        occ |= _points_in_polygon(gx, gy, np.asarray(poly, float))
    free = free_from_occupied(occ, resolution_m, robot_radius_m, (xmin, ymin), inside_xy)
    return RoomMap(walls=walls, obstacle_points=np.zeros((0, 2)), free=free, occupied=occ,
                   origin_x_m=xmin, origin_y_m=ymin, resolution_m=resolution_m, points=np.zeros((0, 3)))


def _points_in_polygon(gx: np.ndarray, gy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    inside = np.zeros(gx.shape, bool)
    n = poly.shape[0]
    for k in range(n):
        x0, y0 = poly[k]
        x1, y1 = poly[(k + 1) % n]
        cond = (y0 > gy) != (y1 > gy)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x0 + (gy - y0) * (x1 - x0) / (y1 - y0)
        inside ^= cond & (gx < xc)
    return inside


def dilate(mask: np.ndarray, radius_cells: int) -> np.ndarray:
    """Binary dilation by a disc of `radius_cells`."""
    if radius_cells <= 0:
        return mask.copy()
    out = mask.copy()
    nx, ny = mask.shape
    for di in range(-radius_cells, radius_cells + 1):
        for dj in range(-radius_cells, radius_cells + 1):
            if di * di + dj * dj > radius_cells * radius_cells:
                continue
            src = mask[max(0, -di):nx - max(0, di), max(0, -dj):ny - max(0, dj)]
            out[max(0, di):nx - max(0, -di), max(0, dj):ny - max(0, -dj)] |= src
    return out


def free_from_occupied(occ: np.ndarray, resolution_m: float, robot_radius_m: float,
                       origin_xy: tuple[float, float], inside_xy: tuple[float, float],
                       passable: np.ndarray | None = None) -> np.ndarray:
    """Free cells for the robot centre: not within the robot radius of evidence, connected to `inside_xy`.
    `passable` cells are free for the robot centre whatever lies near them (the robot's driven trail)."""
    blocked = dilate(occ, int(math.ceil(robot_radius_m / resolution_m)))
    if passable is not None:
        blocked &= ~passable
    nx, ny = occ.shape
    i0 = int(math.floor((inside_xy[0] - origin_xy[0]) / resolution_m))
    j0 = int(math.floor((inside_xy[1] - origin_xy[1]) / resolution_m))
    free = np.zeros_like(occ)
    if not (0 <= i0 < nx and 0 <= j0 < ny):
        return free
    if blocked[i0, j0]:
        # the start itself must be free: search the nearest unblocked cell
        ii, jj = np.nonzero(~blocked)
        if ii.size == 0:
            return free
        k = int(np.argmin((ii - i0) ** 2 + (jj - j0) ** 2))
        i0, j0 = int(ii[k]), int(jj[k])
    stack = [(i0, j0)]
    free[i0, j0] = True
    while stack:
        i, j = stack.pop()
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < nx and 0 <= b < ny and not free[a, b] and not blocked[a, b]:
                free[a, b] = True
                stack.append((a, b))
    return free


def _grid_dijkstra(free: np.ndarray, start: tuple[int, int], resolution_m: float,
                   cell_weight: np.ndarray | None) -> np.ndarray:
    """(nx, ny) shortest 8-connected path length over `free` cells from the cell `start`, inf where
    unreachable; a step into cell (a, b) costs its length (times `cell_weight[a, b]`). SciPy's Dijkstra on the
    free cells' graph gives the same floats as a cell-by-cell heap search (each distance is the least d + step
    over its neighbours, added in the same order), 6.7x faster on grids of 20-120 cells a side."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    nx, ny = free.shape
    dist = np.full((nx, ny), np.inf)
    nodes = free.copy()
    nodes[start] = True  # a start off the free space still steps onto it (as the field's callers expect)
    index = np.full((nx, ny), -1, np.int64)
    index[nodes] = np.arange(int(np.count_nonzero(nodes)))
    rows, cols, weights = [], [], []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if not (di or dj):
                continue
            c = resolution_m * math.hypot(di, dj)
            src = (slice(max(0, -di), nx - max(0, di)), slice(max(0, -dj), ny - max(0, dj)))
            dst = (slice(max(0, di), nx + min(0, di)), slice(max(0, dj), ny + min(0, dj)))
            both = nodes[src] & free[dst]
            rows.append(index[src][both])
            cols.append(index[dst][both])
            weights.append(np.full(rows[-1].shape, c) if cell_weight is None else c * cell_weight[dst][both])
    n = int(index.max()) + 1
    graph = csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    d = dijkstra(graph, directed=True, indices=int(index[start]))
    dist[nodes] = d[index[nodes]]
    return dist
