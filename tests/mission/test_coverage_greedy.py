"""Greedy coverage (seed slides 26-29) on toy grids with a known best cell."""

import math

import numpy as np

from service.mission.coverage import (ConfigGrid, CoverageState, StencilCache, apply_stop, choose_next_stop,
                                      stop_gain, stop_plan)
from service.mission.roommap import grid_from_segments
from service.mission.sic import MAYBE, YES, analytic_sic

RES_M = 0.1


def _box_room(w=4.0, h=3.0):
    walls = np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], float)
    return grid_from_segments(walls, [], (-0.2, -0.2, w + 0.2, h + 0.2), RES_M, 0.15, (w / 2, h / 2))


def test_stencil_covers_the_image_pose_itself_as_yes():
    room = _box_room()
    cache = StencilCache(analytic_sic(), RES_M)
    st = cache.get(0, 2.0)
    zero = np.all(st.offsets == 0, axis=1)
    assert zero.sum() == 1 and st.levels[zero][0] == YES
    # bigger scene distance -> bigger cover (slide 21)
    assert cache.get(0, 3.0).offsets.shape[0] > st.offsets.shape[0]


def test_two_overlapping_maybes_count_as_yes():
    room = _box_room()
    grid = ConfigGrid.from_room(room)
    state = CoverageState.empty(grid)
    cache = StencilCache(analytic_sic(), RES_M)
    plan = stop_plan(room, 2.0, 1.5, 0.0)
    g1 = stop_gain(state, cache, plan)
    added = apply_stop(state, cache, plan)
    assert math.isclose(g1, added, rel_tol=1e-9)
    # the same stop again adds the Maybe cells (now seen twice) and nothing else
    n_maybe_once = np.count_nonzero((state.maybe == 1) & ~state.yes)
    g2 = stop_gain(state, cache, plan)
    assert math.isclose(g2, n_maybe_once * grid.cell_volume, rel_tol=1e-9)
    apply_stop(state, cache, plan)
    assert stop_gain(state, cache, plan) == 0.0


def test_greedy_picks_the_uncovered_cell():
    """Everything covered but a pocket around (3.0, 1.5): the greedy choice is the candidate in the pocket."""
    room = _box_room()
    grid = ConfigGrid.from_room(room)
    state = CoverageState.empty(grid)
    cache = StencilCache(analytic_sic(), RES_M)
    xs = (np.arange(grid.shape[0]) + 0.5) * RES_M + grid.origin_x_m
    ys = (np.arange(grid.shape[1]) + 0.5) * RES_M + grid.origin_y_m
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    state.yes[:] = (np.hypot(gx - 3.0, gy - 1.5) > 0.35)[:, :, None]
    cands = np.array([[0.8, 1.5], [1.6, 1.5], [3.0, 1.5], [2.4, 0.6]])
    travel = np.zeros(room.shape)  # no travel cost: pure gain
    choice = choose_next_stop(state, cache, room, cands, travel, stop_cost_m=1.0)
    assert choice is not None
    assert (choice.plan.x_m, choice.plan.y_m) == (3.0, 1.5)
    gains = [stop_gain(state, cache, stop_plan(room, x, y, 0.0)) for x, y in cands]
    assert gains[0] == 0.0 and int(np.argmax(gains)) == 2


def test_travel_cost_trades_gain_for_distance():
    room = _box_room()
    grid = ConfigGrid.from_room(room)
    state = CoverageState.empty(grid)
    cache = StencilCache(analytic_sic(), RES_M)
    near, far = np.array([1.0, 1.5]), np.array([3.0, 1.5])
    travel = room.geodesic_from(*near)
    choice = choose_next_stop(state, cache, room, np.array([near, far]), travel, stop_cost_m=0.5)
    assert (choice.plan.x_m, choice.plan.y_m) == tuple(near)


def test_lawnmower_sweeps_rows_and_random_walk_stays_reachable():
    from service.mission.baselines import LawnmowerPlanner, RandomWalkPlanner

    room = _box_room()
    state = CoverageState.empty(ConfigGrid.from_room(room))
    lm = LawnmowerPlanner(1.0)
    stops = []
    while (p := lm.next_stop((2.0, 1.5), room, state)) is not None:
        stops.append((p.x_m, p.y_m))
        assert len(p.headings_rad) == 12 and room.is_free(p.x_m, p.y_m)
    ys = sorted({round(y, 3) for _, y in stops})
    assert len(ys) >= 2 and all(abs(b - a - 1.0) < 1e-6 for a, b in zip(ys, ys[1:]))
    # boustrophedon: consecutive rows run in opposite directions
    row0 = [x for x, y in stops if round(y, 3) == ys[0]]
    row1 = [x for x, y in stops if round(y, 3) == ys[1]]
    assert row0 == sorted(row0) and row1 == sorted(row1, reverse=True)
    rw = RandomWalkPlanner(np.random.default_rng(0), max_step_m=1.5, max_stops=20)
    at = (2.0, 1.5)
    for _ in range(20):
        p = rw.next_stop(at, room, state)
        assert room.is_free(p.x_m, p.y_m) and math.hypot(p.x_m - at[0], p.y_m - at[1]) < 1.5 + 1e-9
        at = (p.x_m, p.y_m)
    assert rw.next_stop(at, room, state) is None
