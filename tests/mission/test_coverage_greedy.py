"""Greedy coverage (seed slides 26-29) on toy grids with a known best cell."""

import math

import numpy as np
import pytest

from service.mission.coverage import (
    ANGLE_RES_DEG,
    ConfigGrid,
    CoverageState,
    StencilCache,
    apply_stop,
    choose_next_stop,
    stop_gain,
    stop_plan,
)
from service.mission.roommap import grid_from_segments
from service.mission.sic import YES, analytic_sic
from visnav.se2 import wrap_angle

RES_M = 0.1
DOOR_OVER_A_MIN = 3.0


def _box_room(w=4.0, h=3.0):
    walls = np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], float)
    return grid_from_segments(walls, [], (-0.2, -0.2, w + 0.2, h + 0.2), RES_M, 0.15, (w / 2, h / 2))


def test_stencil_covers_the_image_pose_itself_as_yes():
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


# ---------------------------------------------------------------- drift-bounded stops (StopRelocaliser)
RELOC_SLIP_DEG = 8.0
RELOC_HEADING_TOL_DEG = 2.5
RELOC_REMAINING_FRACTION = 0.3
"""the estimator keeps robust (Huber) weights from the odometry linearisation point while the correction stays
below its 0.05 rad relinearisation threshold, so one stop removes most of a slip, not all (measured 8.1 -> 0.55-1.9
deg); the next stop's keyframes take the rest."""
RELOC_POS_TOL_M = 0.10


def test_heading_consensus_drops_one_confident_outlier():
    from service.mission.mission import heading_consensus

    offs = np.radians([4.1, 3.8, 4.3, 4.0, -9.0])  # one wrong relative pose (seen with 251 inliers)
    med, ok = heading_consensus(offs, math.radians(2.0))
    assert abs(math.degrees(med) - 4.0) < 0.2
    assert ok.tolist() == [True, True, True, True, False]


@pytest.mark.slow
def test_stop_relocalisation_removes_an_unmeasured_heading_slip():
    """A stop 0.8 m from the scan, after a heading slip odometry never saw: the keyframes put it right."""
    from factors.measurements import REFERENCE, PoseCoincidence, PosePrior
    from frontend.features import extract
    from service.mission.local_context import LocalMissionContext, relative_pose_of
    from service.mission.mission import StopRelocaliser
    from service.sim.robot import SimRobot
    from service.sim.world import load_world, shipped_world_path

    world = load_world(shipped_world_path("small"))
    sim = SimRobot(world, "ideal", seed=3)
    ctx = LocalMissionContext(sim)
    start = tuple(sim.true_pose)
    ctx.add(PosePrior(REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-6, 1e-6, 1e-8])))
    ctx.add(PoseCoincidence(ctx.pose_key, REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-8, 1e-8, 1e-10])))
    reloc = StopRelocaliser(ctx)
    step = math.radians(30.0)
    scan = []
    for _ in range(12):  # the scan's first images, every 30 degrees (slide 24), X0 = R the first
        scan.append((ctx.pose_key, extract(ctx.capture())))
        ctx.move(step, 0.0)
    assert reloc.relocalise(scan).panorama_links >= 8  # no keyframes yet: the scan is tied by its rotations
    for key, f in scan:
        reloc.add_keyframe(key, f)
    ctx.move(math.radians(-60.0), 0.8)
    x, y, th = sim.true_pose
    sim.teleport((x, y, th + math.radians(RELOC_SLIP_DEG)))  # a slip the odometry does not report

    def heading_err_deg():
        truth = relative_pose_of(start, tuple(sim.true_pose))
        est = ctx.estimate(ctx.pose_key)[0]
        return math.degrees(wrap_angle(est[2] - truth[2])), truth, est

    before, _, _ = heading_err_deg()
    assert abs(before) > RELOC_SLIP_DEG / 2
    shots = []
    for _ in range(12):
        shots.append((ctx.pose_key, extract(ctx.capture())))
        ctx.move(step, 0.0)
    rep = reloc.relocalise(shots)
    after, truth, est = heading_err_deg()
    assert rep.keyframe_links >= 2 and rep.panorama_links >= 8, rep
    assert abs(after) < min(RELOC_HEADING_TOL_DEG, RELOC_REMAINING_FRACTION * abs(before)), (before, after, rep)
    assert math.hypot(est[0] - truth[0], est[1] - truth[1]) < RELOC_POS_TOL_M


ROTATION_TOL_DEG = 0.05


def test_rotation_between_two_images_at_one_position_is_exact():
    """A pure rotation (the planar two-view model is degenerate there): the azimuth shift of the matches."""
    from frontend.features import extract
    from service.mission.visual_odometry import rotation_between
    from service.sim.robot import SimRobot
    from service.sim.world import load_world, shipped_world_path

    sim = SimRobot(load_world(shipped_world_path("small")), "ideal", seed=1)
    x, y, th = sim.true_pose
    for dth_deg in (30.0, -27.5):
        a = extract(sim.render_at((x, y, th)))
        b = extract(sim.render_at((x, y, th + math.radians(dth_deg))))
        got = rotation_between(sim.camera, a, b)
        assert got is not None
        assert abs(math.degrees(got[0]) - dth_deg) < ROTATION_TOL_DEG, got


def test_search_space_with_unknown_space_draws_the_stop_to_the_doorway():
    """A scanned room A and, through a doorway, unknown space (room B, never scanned). With the unknown cells
    in the search space (rays reaching through them), a stop in the doorway looking into B beats a second
    stop in the already imaged A; without them, B is worth nothing."""
    from dataclasses import replace

    from service.mission.coverage import rays_through_unknown

    walls = np.array([[0, 0, 8, 0], [8, 0, 8, 3], [8, 3, 0, 3], [0, 3, 0, 0],
                      [4, 0, 4, 1.0], [4, 2.0, 4, 3]], float)  # a door 1 m wide at x = 4
    room = grid_from_segments(walls, [], (-0.2, -0.2, 8.2, 3.2), RES_M, 0.15, (2.0, 1.5))
    xs = (np.arange(room.shape[0]) + 0.5) * RES_M + room.origin_x_m
    east = (xs > 4.1)[:, None] & room.free
    # what a scan in room A knows: room B is unknown (reachable, unseen), closed for path planning
    known = replace(room, free=room.free & ~east, occupied=room.occupied | east, unknown=east.copy())
    from service.mission.sic import load_sic

    cache = StencilCache(load_sic(), RES_M)
    a_stop, door_stop = np.array([1.2, 1.5]), np.array([3.6, 1.5])
    picks = {}  # gain of the doorway stop over that of the second stop in A
    for with_unknown in (False, True):
        state = CoverageState.empty(ConfigGrid.from_room(known, with_unknown))
        rays = rays_through_unknown(known) if with_unknown else known
        apply_stop(state, cache, stop_plan(rays, 2.0, 1.5, 0.0))  # the first stop, at the scan position
        gains = [stop_gain(state, cache, stop_plan(rays, x, y, 0.0)) for x, y in (a_stop, door_stop)]
        picks[with_unknown] = gains[1] / gains[0]
        if with_unknown:
            # the doorway's images facing B see B's far wall, not the closure at the door
            assert stop_plan(rays, 3.6, 1.5, 0.0).dists_m[0] > 4.0
            assert stop_plan(known, 3.6, 1.5, 0.0).dists_m[0] < 1.0
    # the doorway stop wins with the unknown space, by far more than without it (A's east-facing poses only)
    assert picks[True] > DOOR_OVER_A_MIN and picks[True] > 2.0 * picks[False], picks


def test_stop_gain_counts_each_newly_covered_cell_once_over_many_stops():
    """The gain is the number of distinct (cell, heading) entries the stop makes Yes (a Yes entry, or a Maybe
    seen twice, counting the earlier stops' Maybes), times the cell volume; applying the stop adds exactly it."""
    from service.mission.coverage import _stop_cells

    room = _box_room(6.0, 4.0)
    grid = ConfigGrid.from_room(room)
    state = CoverageState.empty(grid)
    cache = StencilCache(analytic_sic(), RES_M)
    rng = np.random.default_rng(3)
    for _ in range(6):
        plan = stop_plan(room, rng.uniform(0.8, 5.2), rng.uniform(0.8, 3.2), rng.choice([0.0, 15.0]))
        yes_idx, maybe_idx = _stop_cells(state, cache, plan)
        yes, maybe = state.yes.ravel(), state.maybe.ravel()
        seen_twice: dict[int, int] = {}
        for c in maybe_idx.tolist():
            seen_twice[c] = seen_twice.get(c, int(maybe[c])) + 1
        expected = {c for c in yes_idx.tolist() if not yes[c]}
        expected |= {c for c, n in seen_twice.items() if n >= 2 and not yes[c]}
        assert maybe_idx.size > 0 and len(expected) > 0
        g = stop_gain(state, cache, plan)
        assert math.isclose(g, len(expected) * grid.cell_volume, rel_tol=1e-12)
        assert math.isclose(apply_stop(state, cache, plan), g, rel_tol=1e-12)


def _cells_one_by_one(state, cache, plan):
    """The stop's cells read offset by offset: on the grid, on a free cell, its heading bin wrapped."""
    g = state.grid
    nx, ny, nt = g.shape
    i0, j0 = g.cell_of(plan.x_m, plan.y_m)
    yes, maybe = [], []
    for h, d in zip(plan.headings_rad, plan.dists_m):
        k0 = int(round(math.degrees(h) / ANGLE_RES_DEG)) % nt
        st = cache.get(k0, d)
        for (di, dj, dk), lv in zip(st.offsets.tolist(), st.levels.tolist()):
            i, j = i0 + di, j0 + dj
            if 0 <= i < nx and 0 <= j < ny and g.free[i, j]:
                (yes if lv == YES else maybe).append((i * ny + j) * nt + (k0 + dk) % nt)
    return yes, maybe


@pytest.mark.parametrize("xy", [(2.0, 1.5), (0.1, 0.1), (3.9, 2.9), (-0.3, 1.5), (-1.5, 1.5), (4.3, 3.2), (5.5, 1.5)])
def test_stop_cells_are_the_offsets_read_one_by_one(xy):
    """The shipped cover (3.5 m reach), inside the grid, at its corners and off it by up to 1.3 m (a stop
    planned on a map that has grown since the grid was made)."""
    from service.mission.coverage import StopPlan, _stop_cells
    from service.mission.sic import load_sic

    room = _box_room()
    state = CoverageState.empty(ConfigGrid.from_room(room))
    cache = StencilCache(load_sic(), RES_M)
    plan = StopPlan(*xy, tuple(math.radians(15.0 + 120.0 * k) for k in range(3)), (6.0, 2.0, 4.0))
    yes, maybe = _stop_cells(state, cache, plan)
    want_yes, want_maybe = _cells_one_by_one(state, cache, plan)
    assert yes.tolist() == want_yes and maybe.tolist() == want_maybe
    assert len(want_yes) + len(want_maybe) > 0
