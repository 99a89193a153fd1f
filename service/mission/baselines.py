"""Stop planners: ours (greedy SIC coverage, slides 26-29) and the two baselines it is compared with.

A stop planner says where the robot goes next; at every stop the robot takes
12 images (every 30 degrees) and tries every not-yet-found target, whatever
the planner. Baselines:
- `LawnmowerPlanner`: boustrophedon sweep of the free space, rows `spacing_m`
  apart, stops `spacing_m` apart along a row; the bench measures the largest
  spacing that still finds every target in every seed.
- `RandomWalkPlanner`: a random reachable free position within `max_step_m`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from service.mission.coverage import (
    CoverageState,
    StencilCache,
    StopPlan,
    candidate_positions,
    choose_next_stop,
    rays_through_unknown,
    stop_plan,
)
from service.mission.roommap import RoomMap

log = logging.getLogger(__name__)


class StopPlanner(Protocol):
    name: str

    def next_stop(self, robot_xy: tuple[float, float], room: RoomMap, state: CoverageState) -> StopPlan | None:
        """The next stop, or None when the planner has nothing left to try."""
        ...


@dataclass
class GreedyCoveragePlanner:
    """Ours: the candidate with the best additional Yes volume per (stop cost + travel) (slides 26-29)."""

    cache: StencilCache
    rng: np.random.Generator
    spacing_m: float = 0.5
    stop_cost_m: float = 1.5
    min_gain_fraction: float = 0.002
    max_candidates: int = 40
    min_revisit_m: float = 0.3
    search_unknown: bool = False
    """the search space holds the map's unknown cells (the state's grid must be built with them, see
    `ConfigGrid.from_room`); the images' scene distances then reach through them (`rays_through_unknown`)."""
    name: str = "ours"
    last_gain_m2rad: float = 0.0
    """Yes volume the latest stop chosen adds (0 before the first)."""
    peak_gain_m2rad: float = 0.0
    """the largest gain of a stop this planner chose (a new map gets a new planner)."""

    def next_stop(self, robot_xy, room, state):
        travel = room.geodesic_from(*robot_xy, robot=True)
        cands = candidate_positions(room, self.spacing_m, self.rng, self.max_candidates)
        # the robot's own position is always a candidate (no travel)
        if room.is_free(*robot_xy):
            cands = np.vstack([cands, np.asarray(robot_xy, float)[None]])
        if state.visited_xy:
            # not where a stop already imaged: the same 12 views again would only count their Maybes twice
            v = np.asarray(state.visited_xy, float)
            d = np.hypot(cands[:, None, 0] - v[None, :, 0], cands[:, None, 1] - v[None, :, 1]).min(axis=1)
            cands = cands[d >= self.min_revisit_m]
        min_gain = self.min_gain_fraction * state.grid.free_volume
        ray_room = rays_through_unknown(room) if self.search_unknown else room
        ch = choose_next_stop(state, self.cache, room, cands, travel, self.stop_cost_m, min_gain=min_gain,
                              ray_room=ray_room)
        if ch is None:
            return None
        log.debug("greedy stop (%.2f, %.2f) gain %.3f m^2rad travel %.2f m of %d candidates",
                  ch.plan.x_m, ch.plan.y_m, ch.gain, ch.travel_m, ch.candidates)
        self.last_gain_m2rad = float(ch.gain)
        self.peak_gain_m2rad = max(self.peak_gain_m2rad, self.last_gain_m2rad)
        return ch.plan

    def diminishing(self, fraction: float) -> bool:
        """The latest stop gains less than `fraction` of the best one so far."""
        return fraction > 0 and self.last_gain_m2rad < fraction * self.peak_gain_m2rad


@dataclass
class LawnmowerPlanner:
    """Boustrophedon sweep over the free space's bounding box, skipping occupied stops."""

    spacing_m: float
    name: str = "lawnmower"
    _stops: list | None = None

    def stops(self, room: RoomMap) -> list[tuple[float, float]]:
        c = room.free_centres()
        xmin, ymin = c.min(0)
        xmax, ymax = c.max(0)
        ys = _centred_range(ymin, ymax, self.spacing_m)
        xs = _centred_range(xmin, xmax, self.spacing_m)
        out = []
        for r, y in enumerate(ys):
            row = xs if r % 2 == 0 else xs[::-1]
            for x in row:
                if room.is_free(x, y):
                    out.append((float(x), float(y)))
                else:
                    # the sweep keeps its pattern; a stop on an obstacle moves to the nearest free cell if close
                    fx, fy = room.nearest_free(x, y)
                    if math.hypot(fx - x, fy - y) < 0.5 * self.spacing_m:
                        out.append((fx, fy))
        return out

    def next_stop(self, robot_xy, room, state):
        if self._stops is None:
            self._stops = self.stops(room)
        if not self._stops:
            return None
        x, y = self._stops.pop(0)
        return stop_plan(room, x, y, 0.0)


def _centred_range(lo: float, hi: float, step: float) -> np.ndarray:
    n = max(1, int(math.floor((hi - lo) / step)) + 1)
    span = (n - 1) * step
    return lo + 0.5 * ((hi - lo) - span) + step * np.arange(n)


@dataclass
class RandomWalkPlanner:
    """A random reachable free position within `max_step_m` of the robot."""

    rng: np.random.Generator
    max_step_m: float = 1.5
    max_stops: int = 200
    name: str = "random"
    _n: int = 0

    def next_stop(self, robot_xy, room, state):
        if self._n >= self.max_stops:
            return None
        self._n += 1
        c = room.free_centres()
        d = np.hypot(c[:, 0] - robot_xy[0], c[:, 1] - robot_xy[1])
        pool = c[(d > 0.3) & (d < self.max_step_m)]
        if pool.shape[0] == 0:
            pool = c
        x, y = pool[self.rng.integers(pool.shape[0])]
        return stop_plan(room, float(x), float(y), float(self.rng.choice([0.0, 15.0])))
