"""The room map against truth (seed slides 23-25): phantoms, free space outside, frontiers, door bumps.

Synthetic scenes with known geometry, one real scan on the simulator, and
the unrefined rules (`RoomEstimationConfig.raw()`, a disc bump rule) as
the behaviour these tests reject.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from frontend.camera import PinholeCamera
from service.mission.report import truth_from_world
from service.mission.room_estimation import (
    RoomEstimationConfig,
    body_to_world,
    ideal_to_body,
    map_from_scans,
    rescue_rotation,
    triangulate_rays,
)
from service.mission.roommap import RoomMap, grid_from_segments
from service.sim.world import load_world, shipped_world_path

ROTATION_TOL_DEG = 0.25
POINT_NOISE_M = 0.02
PHANTOM_FREE_RADIUS_M = 0.15
REAL_WALL_ERR_TOL_M = 0.10
# occupied-cell precision of one rendered scan varies with the path the scan takes (which relative
# poses came out general or planar moves the robot a little): `bench/roommap.py`, room, seeds 0-2,
# two front-end versions: 0.73-0.93 (median 0.83); the phantom-room checks are the point here
REAL_PRECISION_MIN = 0.70
ROBOT_RADIUS_M = RoomEstimationConfig().robot_radius_m
PATH_CLEARANCE_M = 0.12  # extra clearance of a planned path to the non-free cells through a 0.6 m door

_BENCH = Path(__file__).resolve().parents[2] / "bench" / "roommap.py"


def _bench():
    from bench import roommap

    return roommap


def _room_points(rng, w=5.0, h=4.0, n=500, gap=None):
    """Wall points of a w x h room (all heights 0.1-1.9 m), a box at (3.5, 2.0); `gap` = (y0, y1) door in x = w."""
    walls = np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], float)
    pts = []
    for x0, y0, x1, y1 in walls:
        t = rng.uniform(0, 1, n)
        p = np.stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), rng.uniform(0.1, 1.9, n)], 1)
        if gap is not None and x0 == w and x1 == w:
            p = p[(p[:, 1] < gap[0]) | (p[:, 1] > gap[1])]
        pts.append(p)
    t = rng.uniform(-0.2, 0.2, 150)
    pts.append(np.stack([np.full(150, 3.3), 2.0 + t, rng.uniform(0.1, 0.9, 150)], 1))
    p = np.concatenate(pts)
    return walls, p + rng.normal(0, POINT_NOISE_M, p.shape) * np.array([1, 1, 0.3])


# ------------------------------------------------------------------ phantoms
def test_ray_check_removes_a_phantom_in_free_space_and_keeps_the_box():
    rng = np.random.default_rng(5)
    _, pts = _room_points(rng)
    # a mis-triangulated patch 1 m in front of the start, where rays to the east wall pass (slide 25 band)
    phantom = np.stack([rng.normal(2.5, 0.05, 40), rng.normal(1.0, 0.05, 40), rng.uniform(0.5, 1.2, 40)], 1)
    pts = np.concatenate([pts, phantom])
    start = (1.5, 2.0)
    ours = map_from_scans([(start, pts)], RoomEstimationConfig())
    raw = map_from_scans([(start, pts)], RoomEstimationConfig.raw())
    i, j = ours.cell_of(2.5, 1.0)
    assert raw.evidence[i - 1:i + 2, j - 1:j + 2].any(), "the raw map keeps the phantom"
    assert not ours.evidence[i - 1:i + 2, j - 1:j + 2].any()
    assert ours.is_free(2.5, 1.0) and not raw.is_free(2.5, 1.0)
    assert ours.rejected_points.shape[0] >= 30
    # the box (rays to the wall behind it are hidden by it) stays, and its unseen body (x 3.3-3.7) is not free
    assert not ours.is_free(3.35, 2.0)
    assert not ours.is_free(3.6, 2.0) and not ours.is_free(3.7, 2.0)
    assert raw.is_free(3.7, 2.0), "the raw map fills the box's shadow, its body included"
    bi, bj = ours.cell_of(3.3, 2.0)
    assert ours.evidence[bi - 1:bi + 2, bj - 1:bj + 2].any()


def test_points_behind_a_wall_do_not_open_free_space_outside():
    rng = np.random.default_rng(6)
    _, pts = _room_points(rng)
    # a textureless 0.6 m of the north wall, and mis-triangulated points 1-2 m behind it (too-far depths)
    pts = pts[~((pts[:, 1] > 3.8) & (pts[:, 0] > 1.8) & (pts[:, 0] < 2.4))]
    far = np.stack([rng.uniform(1.0, 3.0, 40), rng.uniform(5.0, 6.0, 40), rng.uniform(0.2, 1.8, 40)], 1)
    pts = np.concatenate([pts, far])
    start = (1.5, 2.0)
    ours = map_from_scans([(start, pts)], RoomEstimationConfig())
    raw = map_from_scans([(start, pts)], RoomEstimationConfig.raw())
    c = raw.free_centres()
    assert np.any(c[:, 1] > 4.0), "the raw map leaks free space behind the wall"
    c = ours.free_centres()
    assert c.shape[0] > 100
    assert np.all((c[:, 0] > 0) & (c[:, 0] < 5.0) & (c[:, 1] > 0) & (c[:, 1] < 4.0))


# ------------------------------------------------------------------ frontiers
def test_closed_room_has_no_frontier_and_a_doorway_keeps_one():
    rng = np.random.default_rng(7)
    start = (1.5, 2.0)
    _, pts = _room_points(rng, n=120)  # sparse walls: a cell or two of evidence, gaps between
    ours = map_from_scans([(start, pts)], RoomEstimationConfig())
    raw = map_from_scans([(start, pts)], RoomEstimationConfig.raw())
    assert raw.frontier_mask(ROBOT_RADIUS_M).sum() > 20, "raw map: unknown behind walls makes frontiers"
    assert ours.frontier_mask(ROBOT_RADIUS_M).sum() == 0
    # a 1.2 m doorway in the east wall with the next room's wall seen through it
    _, pts = _room_points(rng, gap=(1.4, 2.6))
    beyond = np.stack([np.full(120, 8.0), rng.uniform(1.0, 3.0, 120), rng.uniform(0.1, 1.9, 120)], 1)
    door = map_from_scans([(start, np.concatenate([pts, beyond]))], RoomEstimationConfig())
    fr = door.frontier_mask(ROBOT_RADIUS_M)
    assert fr.sum() > 0
    c = door.free_centres()
    assert door.is_free(5.0, 2.0), "the doorway is free"
    ii, jj = np.nonzero(fr)
    fx = door.origin_x_m + (ii + 0.5) * door.resolution_m
    assert np.all(fx > 4.5), "frontiers only through the doorway"
    assert c.shape[0] > 100


# ------------------------------------------------------------------ rotation rescue
def _pair_rays(rng, dtheta_rad, baseline_m=0.3):
    n = 400
    X = np.stack([rng.uniform(-2.0, 2.0, n), rng.uniform(-1.3, 0.4, n), rng.uniform(3.0, 5.0, n)], 1)
    c, s = math.cos(dtheta_rad), math.sin(dtheta_rad)
    R_ab = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    t_ab = baseline_m * np.array([-1.0, 0.0, 0.0])
    ra = X / np.linalg.norm(X, axis=1, keepdims=True)
    Xb = (X - t_ab) @ R_ab
    rb = Xb / np.linalg.norm(Xb, axis=1, keepdims=True)
    return X, {"ra": ra, "rb": rb, "bearing": math.pi / 2, "baseline_m": baseline_m, "rotation_known": False}


def test_rotation_rescue_recovers_a_pair_yaw_from_the_other_pairs():
    rng = np.random.default_rng(8)
    cam = PinholeCamera()
    cfg = RoomEstimationConfig()
    true_dth = math.radians(2.0)
    X, rays = _pair_rays(rng, true_dth)
    pose = np.array([0.0, 0.0, 0.0])
    truth_w = body_to_world(ideal_to_body(X, cam.height_m, cam.forward_offset_m), pose)
    # a zero rotation puts the pair's points far off (a phantom wall)
    p0, _ = triangulate_rays(rays["ra"], rays["rb"], 0.0, math.pi / 2, 0.3, cam, cfg)
    assert p0.shape[0] < 0.5 * X.shape[0] or np.median(np.abs(p0[:, 0] - np.median(truth_w[:, 0]))) > 0.3
    got = rescue_rotation(rays, pose, truth_w + rng.normal(0, POINT_NOISE_M, truth_w.shape), cam, cfg)
    assert got is not None
    pb, dth = got
    assert abs(math.degrees(dth - true_dth)) < ROTATION_TOL_DEG
    assert pb.shape[0] > 0.8 * X.shape[0]
    # nothing agrees (the others saw another place): the pair is dropped, not guessed
    assert rescue_rotation(rays, pose, truth_w + np.array([10.0, 10.0, 0.0]), cam, cfg) is None


# ------------------------------------------------------------------ door bumps
def _legacy_mark_blocked(room, p, th):
    """A disc bump rule: cells within ~0.22 m of 0.15-0.45 m ahead closed."""
    for s in np.arange(0.15, 0.45, room.resolution_m * 0.5):
        i, j = room.cell_of(p[0] + s * math.cos(th), p[1] + s * math.sin(th))
        for di in (-2, -1, 0, 1, 2):
            for dj in (-2, -1, 0, 1, 2):
                if room.inside(i + di, j + dj) and di * di + dj * dj <= 5:
                    room.free[i + di, j + dj] = False


def _door_map():
    world = load_world(shipped_world_path("two_rooms"))
    truth = truth_from_world(world, (0.0, 0.0, 0.0))
    room = grid_from_segments(truth.walls, truth.obstacles, (-0.5, -0.5, 11.5, 6.5), 0.1, ROBOT_RADIUS_M, (3.0, 3.0))
    return world, room


def _passable(room, a, b):
    d = room.geodesic_from(*a)
    return room.is_free(*b) and bool(np.isfinite(d[room.cell_of(*b)]))


@pytest.mark.parametrize("rule", ["legacy", "mark_blocked"])
def test_bumps_on_a_door_post_leave_the_door_open(rule):
    world, room = _door_map()
    dx, dy = world.doorways[0].center  # door in the wall x = 6
    a, b = (dx - 0.8, dy), (dx + 0.8, dy)
    assert _passable(room, a, b)
    for off in (0.25, 0.0, -0.25):  # the robot believes it is off the centre line when the bumper fires
        p = (dx - 0.25, dy + off)
        if rule == "legacy":
            _legacy_mark_blocked(room, p, 0.0)
        else:
            room.mark_blocked(p[0], p[1], 0.0, ROBOT_RADIUS_M)
    if rule == "legacy":
        assert not _passable(room, a, b), "the disc rule shuts the door"
    else:
        assert _passable(room, a, b)


def test_a_bump_in_open_space_closes_the_cells_ahead():
    _, room = _door_map()
    x, y = 3.0, 3.0
    n = room.mark_blocked(x, y, math.pi / 2, ROBOT_RADIUS_M)
    assert n > 5
    assert not room.is_free(x, y + ROBOT_RADIUS_M + 0.05)
    assert room.is_free(x, y), "the robot's own cell stays free"
    assert room.is_free(x, y - 0.3) and room.is_free(x + 0.6, y + 0.3)


# ------------------------------------------------------------------ simulator truth
@pytest.mark.slow
def test_real_scan_matches_simulator_truth():
    """room seed 1: a pair whose images give no rotation must not make a phantom room 5 m outside."""
    bench = _bench()
    world = load_world(shipped_world_path("room"))
    sc = bench.scan(world, 1, None, RoomEstimationConfig(), "ours")
    room = map_from_scans([(sc["origin_xy"], sc["points_w"])], RoomEstimationConfig())
    s = bench.score_map(room, world, sc["ref_wTb"])
    assert s["free_outside_room"] == 0, s
    assert s["phantom_cells"] <= 2, s
    assert s["long_wall_err_m_median"] < REAL_WALL_ERR_TOL_M, s
    assert s["occ_precision"] > REAL_PRECISION_MIN, s
    assert s["obstacles_seen"] == len(world.obstacles), s


# ------------------------------------------------------------------ path planning
def test_paths_keep_off_the_edge_of_the_free_space_where_there_is_room():
    from service.mission.roommap import RoomMap

    # a 4 x 2 m room of free cells (already the robot-centre free space) split by a wall at x = 2 m with a
    # 0.6 m door at y 0.4-1.0 m, off the straight line from start to goal: the path bends through it
    res = 0.1
    free = np.zeros((40, 20), bool)
    free[1:39, 1:19] = True
    free[19:21, :] = False
    free[19:21, 4:10] = True
    room = RoomMap(np.zeros((0, 4)), np.zeros((0, 3)), free, ~free, 0.0, 0.0, res, np.zeros((0, 3)))
    ii, jj = np.nonzero(~free)
    cx, cy = (ii + 0.5) * res, (jj + 0.5) * res

    def clearance_m(path):
        pts = np.array(path)
        return min(float(np.min(np.hypot(cx - x, cy - y)))
                   for a, b in zip(pts[:-1], pts[1:]) for x, y in (a + t * (b - a) for t in np.linspace(0, 1, 50)))

    path = room.plan_path((0.5, 1.6), (3.5, 1.6))
    assert path is not None
    # measured: 0.13 m with the edge-cell cost, 0.092 m for the plain shortest path grazing the door post
    assert clearance_m(path) >= PATH_CLEARANCE_M, path
    # a one-cell passage (nothing but edge cells) is still planned through
    free2 = free.copy()
    free2[19:21, 4:10] = False
    free2[19:21, 6] = True
    room2 = RoomMap(np.zeros((0, 4)), np.zeros((0, 3)), free2, ~free2, 0.0, 0.0, res, np.zeros((0, 3)))
    assert room2.plan_path((0.5, 1.6), (3.5, 1.6)) is not None


def test_a_start_on_a_cut_off_sliver_joins_the_free_space_nearby():
    """Bumps can cut a few free cells off (`mark_blocked` only keeps big components whole); a robot standing
    there still gets a path from the nearest cell that reaches the goal, unless that is far and another
    component is nearer."""
    from service.mission.roommap import RoomMap

    res = 0.1
    free = np.zeros((40, 20), bool)
    free[1:39, 1:19] = True
    free[8:11, 8:11] = False
    free[9, 9] = True  # a one-cell sliver ringed by closed cells, the robot on it
    room = RoomMap(np.zeros((0, 4)), np.zeros((0, 3)), free, ~free, 0.0, 0.0, res, np.zeros((0, 3)))
    start = (0.95, 0.95)
    path = room.plan_path(start, (3.5, 1.6))
    assert path is not None and path[0] == start
    assert math.hypot(path[1][0] - start[0], path[1][1] - start[1]) < 3.0
    assert math.hypot(path[-1][0] - 3.5, path[-1][1] - 1.6) < 1e-9
    # a second room 1.5 m away from the goal's room, the start in it: no path (no joining across a wall)
    free3 = np.zeros((60, 20), bool)
    free3[1:20, 1:19] = True
    free3[35:59, 1:19] = True
    room3 = RoomMap(np.zeros((0, 4)), np.zeros((0, 3)), free3, ~free3, 0.0, 0.0, res, np.zeros((0, 3)))
    assert room3.plan_path((1.0, 1.0), (5.0, 1.0)) is None


def _two_halves_joined_by_one_cell():
    """A 3 m x 2 m free grid split by a 1 m thick wall (x = 1-2 m) with a one-cell tunnel through it (a passage
    that only bumps can prove blocked)."""
    free = np.ones((30, 20), bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    free[10:20, :] = False
    free[10:20, 10] = True
    occ = ~free
    return RoomMap(walls=np.zeros((0, 4)), obstacle_points=np.zeros((0, 2)), free=free, occupied=occ,
                   origin_x_m=0.0, origin_y_m=0.0, resolution_m=0.1, points=np.zeros((0, 3)))


def test_futile_bumps_never_close_a_passage_that_splits_the_map():
    """l_room: closing a passage after two bumps at one place cut a target off (bumps of a mislocalised
    robot); the futile bumps are remembered instead, for the plan's start hop."""
    room = _two_halves_joined_by_one_cell()
    a, b = (0.75, 1.05), (2.25, 1.05)
    for _ in range(3):
        assert room.mark_blocked(1.45, 1.05, 0.0, ROBOT_RADIUS_M) == 0
    assert _passable(room, a, b)
    assert len(room.futile_bumps_m) == 3


def test_futile_bumps_at_different_places_keep_the_passage():
    room = _two_halves_joined_by_one_cell()
    a, b = (0.75, 1.05), (2.25, 1.05)
    assert room.mark_blocked(1.45, 1.05, 0.0, ROBOT_RADIUS_M) == 0
    # a futile bump 0.5 m further along the tunnel is judged on its own
    assert room.mark_blocked(1.05, 1.05, 0.0, ROBOT_RADIUS_M) == 0
    assert _passable(room, a, b)


def _pocket_behind_a_wall(evidence_in_wall: bool):
    """Free space x < 1.4 m and a free pocket x > 1.8 m, split by a wall at x = 1.5-1.7 m (scan evidence when
    `evidence_in_wall`, else only cells the planning radius closed)."""
    free = np.ones((30, 20), bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False
    free[14:18, :] = False
    evidence = np.zeros_like(free)
    if evidence_in_wall:
        evidence[15:17, :] = True
    return RoomMap(walls=np.zeros((0, 4)), obstacle_points=np.zeros((0, 2)), free=free, occupied=~free,
                   origin_x_m=0.0, origin_y_m=0.0, resolution_m=0.1, points=np.zeros((0, 3)), evidence=evidence)


def test_a_start_off_the_free_space_never_joins_it_across_wall_evidence():
    start, goal = (1.95, 1.05), (0.5, 1.05)
    assert _pocket_behind_a_wall(evidence_in_wall=False).plan_path(start, goal) is not None
    assert _pocket_behind_a_wall(evidence_in_wall=True).plan_path(start, goal) is None


def test_after_a_futile_bump_the_next_plan_does_not_hop_past_its_contact():
    room = _pocket_behind_a_wall(evidence_in_wall=False)
    room.free[18:, :] = False  # the robot stands on a cell the bumps cut off, next to the wall
    start, goal = (1.85, 1.05), (0.5, 1.05)
    path = room.plan_path(start, goal)
    assert path is not None and math.hypot(path[1][0] - start[0], path[1][1] - start[1]) < 0.7
    heading = math.atan2(path[1][1] - start[1], path[1][0] - start[0])
    assert room.mark_blocked(*start, heading, ROBOT_RADIUS_M) == 0
    again = room.plan_path(start, goal)
    assert again is None or again[1] != path[1], "the same hop into the same contact"


def test_the_robots_distance_field_starts_where_its_paths_can_start():
    # a robot in a pocket cut off by wall evidence: the plain field starts at the nearest free cell (across
    # the wall), the robot's field at the join cell plan_path would use: none, so nothing is reachable
    # and the planner proposes no stop it cannot drive to
    room = _pocket_behind_a_wall(evidence_in_wall=True)
    room.free[18:, :] = False
    start = (1.95, 1.05)
    assert room.join_cell(*start) is None and room.plan_path(start, (0.5, 1.05)) is None
    assert np.isfinite(room.geodesic_from(*start)).any()
    assert not np.isfinite(room.geodesic_from(*start, robot=True)).any()
    # without the evidence the hop is clear: both fields reach the free space, and so does plan_path
    room = _pocket_behind_a_wall(evidence_in_wall=False)
    room.free[18:, :] = False
    assert room.join_cell(*start) is not None and room.plan_path(start, (0.5, 1.05)) is not None
    assert np.isfinite(room.geodesic_from(*start, robot=True)[5, 10])


def test_a_start_beside_a_futile_contact_hops_away_from_it_not_past_it():
    """l_room: a robot standing 0.13 m from a futile bump's contact (inside its 0.15 m radius) found no hop at
    all: every hop "passed" the contact at its own start, and no plan ever left the spot."""
    from service.mission.roommap import RoomMap

    free = np.zeros((30, 20), bool)
    free[1:29, 1:19] = True
    free[13:17, 8:12] = False  # the cells round the robot, closed by its bumps
    room = RoomMap(np.zeros((0, 4)), np.zeros((0, 3)), free, ~free, 0.0, 0.0, 0.1, np.zeros((0, 3)))
    start = (1.5, 1.0)
    room.futile_bumps_m.append((1.5, 1.13))  # ahead of the robot, heading +y
    cell = room.join_cell(*start)
    assert cell is not None and room.plan_path(start, (1.5, 1.6)) is not None
    # the hop comes no nearer the contact than the start is: it leaves the contact, it does not pass it
    (ax, ay), (bx, by) = start, room.centre_of(*cell)
    gaps = [math.hypot(ax + t * (bx - ax) - 1.5, ay + t * (by - ay) - 1.13) for t in np.linspace(0, 1, 50)]
    assert min(gaps) >= gaps[0] - 1e-9
    # a start beside the contact whose only joins lead past it finds none
    room.free[:, :] = False
    room.free[14:17, 14:18] = True  # free cells only beyond the contact
    assert room.join_cell(*start) is None


def _grid(free: np.ndarray, origin_xy: tuple[float, float], evidence: np.ndarray | None = None):
    return RoomMap(walls=np.zeros((0, 4)), obstacle_points=np.zeros((0, 2)), free=free, occupied=~free,
                   origin_x_m=origin_xy[0], origin_y_m=origin_xy[1], resolution_m=0.1, points=np.zeros((0, 3)),
                   unknown=np.zeros_like(free), evidence=np.zeros_like(free) if evidence is None else evidence)


def test_a_rebuilt_map_takes_free_space_back_only_where_its_points_stand():
    """three_rooms: a frontier scan in the first room fitted a wall line across the only door; the rebuilt map
    had no free cell beyond it, in two rooms the robot had scanned and driven through."""
    earlier_free = np.zeros((40, 20), bool)
    earlier_free[2:38, 2:18] = True  # two rooms, x = 0.2-3.8 m, joined at x = 2 m
    earlier = _grid(earlier_free, (0.0, 0.0))
    # the rebuild's grid starts 0.5 m further west; its free space stops at the wall line x = 2 m, and a
    # box's points now stand at (3.0, 1.0)
    free = np.zeros((45, 20), bool)
    free[7:25, 2:18] = True
    evidence = np.zeros_like(free)
    evidence[35, 10] = True
    rebuilt = _grid(free, (-0.5, 0.0), evidence)
    kept = rebuilt.keeping_free(earlier, robot_radius_m=0.2)
    assert kept.is_free(3.5, 0.5) and kept.is_free(2.05, 1.05), "the far room and the door stay free"
    assert not kept.is_free(3.05, 1.05) and not kept.is_free(3.2, 1.05), "within 0.2 m of the new points"
    assert kept.is_free(3.35, 1.05)
    assert not kept.occupied[kept.cell_of(3.5, 0.5)]
    assert kept.plan_path((1.0, 1.0), (3.5, 0.5))[-1] == (3.5, 0.5)
    assert rebuilt.plan_path((1.0, 1.0), (3.5, 0.5))[-1][0] < 2.0, "the rebuilt map alone stops at the wall line"
    # cells the earlier map's bumps had closed stay closed
    earlier.free[30, 15] = False
    assert not rebuilt.keeping_free(earlier, robot_radius_m=0.2).free[35, 15]


def _wall_points(rng, segs, n_per_m=60):
    """Points on the (W, 4) wall segments at heights 0.1-1.9 m, with the scan's noise."""
    pts = []
    for x0, y0, x1, y1 in segs:
        n = int(n_per_m * math.hypot(x1 - x0, y1 - y0))
        t = rng.uniform(0, 1, n)
        pts.append(np.stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), rng.uniform(0.1, 1.9, n)], 1))
    p = np.concatenate(pts)
    return p + rng.normal(0, POINT_NOISE_M, p.shape) * np.array([1, 1, 0.3])


def _rooms_a_and_c():
    """Scans of rooms A (x 0-5 m) and C (x 9-14 m), both 4 m deep, of three in a row; doors at y 1.4-2.6 m
    in x = 5 and x = 9; room B between them seen by no scan."""
    rng = np.random.default_rng(11)
    a = _wall_points(rng, [[0, 0, 5, 0], [0, 4, 5, 4], [0, 0, 0, 4], [5, 0, 5, 1.4], [5, 2.6, 5, 4]])
    c = _wall_points(rng, [[9, 0, 14, 0], [9, 4, 14, 4], [14, 0, 14, 4], [9, 0, 9, 1.4], [9, 2.6, 9, 4]])
    return [((1.5, 2.0), a), ((11.5, 2.0), c)]


def test_the_driven_trail_joins_a_room_no_scan_saw():
    """three_rooms: a homing took the robot from room A through B into C; the scan there mapped C, but its free
    space had no way to the first scan, and every later drive from C had no path."""
    scans = _rooms_a_and_c()
    cfg = RoomEstimationConfig()
    alone = map_from_scans(scans, cfg)
    assert not alone.is_free(11.5, 2.0), "room C's free space is cut off from the first scan's"
    trail = np.array([[1.5, 2.0, 5.0, 2.0], [5.0, 2.0, 7.0, 2.3], [7.0, 2.3, 9.0, 2.0], [9.0, 2.0, 11.5, 2.0]])
    joined = map_from_scans(scans, cfg, trail_m=trail)
    assert joined.is_free(11.5, 2.0) and joined.is_free(7.0, 2.3)
    path = joined.plan_path((11.5, 2.0), (1.5, 2.0))
    assert path is not None and path[-1] == (1.5, 2.0)
    assert not joined.unknown[joined.cell_of(7.0, 2.3)], "the trail is no unknown space"
    # room B stays unknown beside the trail: a frontier for the next scan
    assert joined.unknown[joined.cell_of(7.0, 3.5)]


def test_the_driven_trail_is_not_free_beside_point_evidence():
    scans = _rooms_a_and_c()
    cfg = RoomEstimationConfig()
    # a trail estimated through the wall between A and B, 0.4 m south of the door
    trail = np.array([[1.5, 1.0, 11.5, 1.0]])
    m = map_from_scans(scans, cfg, trail_m=trail)
    for x in (4.9, 5.0, 5.1, 8.9, 9.0, 9.1):
        assert not m.is_free(x, 1.0), f"({x}, 1.0) is within the robot radius of the wall's points"
    assert not m.is_free(11.5, 2.0), "a trail cut by wall evidence joins nothing"
    assert m.is_free(7.0, 1.0) is False, "trail cells cut off from the first scan are not free either"


def _heap_field(free, start, res_m, weight):
    """Shortest 8-connected path lengths by a plain heap search, cell by cell."""
    import heapq

    nx, ny = free.shape
    dist = np.full((nx, ny), np.inf)
    dist[start] = 0.0
    heap = [(0.0, *start)]
    while heap:
        d, i, j = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di or dj) and 0 <= a < nx and 0 <= b < ny and free[a, b]:
                    nd = d + res_m * math.hypot(di, dj) * (1.0 if weight is None else weight[a, b])
                    if nd < dist[a, b]:
                        dist[a, b] = nd
                        heapq.heappush(heap, (nd, a, b))
    return dist


def test_distance_field_is_the_heap_search_to_the_last_bit():
    """Random free masks, edge weights and starts (some off the free space): the same floats, inf alike."""
    from service.mission.roommap import _grid_dijkstra

    rng = np.random.default_rng(7)
    for _ in range(12):
        nx, ny = (int(v) for v in rng.integers(8, 40, 2))
        free = rng.random((nx, ny)) < 0.75
        weight = np.where(rng.random((nx, ny)) < 0.3, 3.0, 1.0)
        start = (int(rng.integers(nx)), int(rng.integers(ny)))
        for w in (None, weight):
            got = _grid_dijkstra(free, start, 0.1, w)
            assert np.array_equal(got, _heap_field(free, start, 0.1, w))
