"""Targets found in unknown space (seen through a doorway) are recognised as unmapped (mission.map_found_targets)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from factors.measurements import REFERENCE, robot, target
from service.mission.drive import DriveOutcome
from service.mission.mission import MissionConfig, _Mission
from service.mission.roommap import RoomMap

RES_M = 0.1


def _room() -> RoomMap:
    # 4 m x 2 m: x < 2 m scanned free space, x >= 2 m unknown (the second room behind a doorway)
    free = np.zeros((40, 20), bool)
    free[:20] = True
    unknown = ~free
    return RoomMap(np.zeros((0, 4)), np.zeros((0, 2)), free, np.zeros_like(free), 0.0, 0.0, RES_M,
                   np.zeros((0, 3)), unknown=unknown)


def _mission(poses: dict[int, tuple[float, float, float]]):
    est = {target(t): (np.array(p), np.eye(3) * 1e-4) for t, p in poses.items()}
    ctx = SimpleNamespace(estimate=lambda key: est.get(key))
    return SimpleNamespace(room=_room(), cfg=MissionConfig(), ctx=ctx)


def test_targets_in_or_next_to_unknown_space_are_unmapped():
    m = _mission({1: (0.5, 1.0, 0.0),    # deep in the scanned room
                  2: (3.0, 1.0, 0.0),    # in the unknown room
                  3: (1.85, 1.0, 0.0),   # 0.15 m from the unknown boundary (< unmapped_target_radius_m)
                  4: (1.4, 1.0, 0.0)})   # 0.6 m from it
    assert _Mission.unmapped_targets(m, [1, 2, 3, 4]) == [2, 3]


def test_a_target_without_an_estimate_or_a_map_without_unknown_space_asks_for_no_scan():
    m = _mission({2: (3.0, 1.0, 0.0)})
    assert _Mission.unmapped_targets(m, [5]) == []
    m.room = RoomMap(m.room.walls, m.room.obstacle_points, m.room.free, m.room.occupied, 0.0, 0.0, RES_M,
                     m.room.points, unknown=None)
    assert _Mission.unmapped_targets(m, [2]) == []


def test_a_target_beyond_the_grid_is_unmapped():
    # homed onto through a doorway into a room no scan reached: its cell lies outside the grid
    m = _mission({6: (5.5, 1.0, 0.0), 7: (-0.5, 1.0, 0.0)})
    assert _Mission.unmapped_targets(m, [6, 7]) == [6, 7]


def _robot_at(m, xy, sigma_m=0.01):
    m.ctx.pose_key = robot(3)
    m.ctx.estimate = lambda key: (np.array([xy[0], xy[1], 0.0]), np.diag([sigma_m ** 2, sigma_m ** 2, 1e-6]))
    m.lost = lambda: _Mission.lost(m)
    return m


def test_the_robot_is_off_the_map_only_beyond_off_map_m_of_the_free_space():
    m = _mission({})
    assert not _Mission.off_map(_robot_at(m, (1.0, 1.0)))   # on a free cell
    assert not _Mission.off_map(_robot_at(m, (2.3, 1.0)))   # 0.35 m past the last free cell centre
    assert _Mission.off_map(_robot_at(m, (2.8, 1.0)))       # 0.85 m past it, in the unknown room
    assert _Mission.off_map(_robot_at(m, (6.0, 1.0)))       # beyond the grid
    # a lost robot's estimate says nothing about where it stands
    assert not _Mission.off_map(_robot_at(m, (2.8, 1.0), sigma_m=2 * MissionConfig().lost_sigma_m))


def test_a_robot_behind_wall_evidence_is_off_the_map_even_next_to_free_space():
    # the robot homed into the room behind a wall the map has, 0.3 m past the last free cell: no hop
    # onto the free space crosses no evidence, so no path leads back, and it is off the map
    m = _mission({})
    evidence = np.zeros_like(m.room.free)
    evidence[20:22, :] = True  # a wall at x = 2.0-2.2 m along the whole room
    r = m.room
    m.room = RoomMap(r.walls, r.obstacle_points, r.free, r.occupied, 0.0, 0.0, RES_M, r.points, unknown=r.unknown,
                     evidence=evidence)
    assert m.room.join_cell(2.3, 1.0) is None
    assert _Mission.off_map(_robot_at(m, (2.3, 1.0)))
    # the same spot with a 1 m door in the wall: the hop through it is clear, and the robot near it is on the map
    evidence[20:22, 5:15] = False
    assert m.room.join_cell(2.3, 1.0) is not None
    assert not _Mission.off_map(_robot_at(m, (2.3, 1.0)))


class _Explorer(SimpleNamespace):
    """A mission's explore with a fake drive and scan: records where it drove and what it scanned."""

    explore = _Mission.explore
    lost = _Mission.lost
    _explore_once = _Mission._explore_once
    _frontier_goal = _Mission._frontier_goal
    off_map = _Mission.off_map
    frontier_left = _Mission.frontier_left
    _reference_xy = _Mission._reference_xy


def _explorer(monkeypatch, reachable, xy=(1.0, 1.0), blocked_at=None):
    """An explorer whose drives succeed where `reachable(goal)` says and whose scans give no map; `drives`
    records each drive's goal and each scan ("scan"), in order."""
    import service.mission.stages.scanning as scanning

    ctx = SimpleNamespace(pose_key=robot(3), progress=lambda *a, **k: None)
    m = _Explorer(room=_room(), cfg=MissionConfig(), ctx=ctx, scans_done=0, scan_origins=[(0.5, 1.0)],
                  frontiers_unreachable=[], drives=[], drv=None, scans=[], ref_key=REFERENCE)
    _robot_at(m, xy)

    def drive_to(goal):
        m.drives.append(goal)
        if blocked_at is not None:  # every drive ends in a bump, the robot at blocked_at(goal)
            _robot_at(m, blocked_at(goal))
            return DriveOutcome.BLOCKED
        return DriveOutcome.REACHED if reachable(goal) else DriveOutcome.NO_PATH

    def scan_gives_no_map(ctx, cfg, previous_scans=(), relpose_config=None, trail_m=None):
        m.drives.append("scan")
        raise scanning.RoomEstimationError("no evidence here")

    m.drive_to = drive_to
    monkeypatch.setattr(scanning, "estimate_room", scan_gives_no_map)
    return m


def test_an_unreachable_frontier_costs_no_scan_and_the_next_one_is_tried(monkeypatch):
    from service.mission.stages.scanning import MAX_FRONTIER_TRIES

    m = _explorer(monkeypatch, reachable=lambda goal: False)
    assert m.frontier_left()
    assert not m.explore()
    # every frontier tried was unreachable: each one once, none scanned, no scan used up
    assert m.scans_done == 0 and "scan" not in m.drives
    assert len(m.drives) == MAX_FRONTIER_TRIES or not m.frontier_left()
    assert len(set(m.drives)) == len(m.drives)
    assert m.frontiers_unreachable == m.drives


def test_a_robot_homed_off_the_map_scans_where_it_stands(monkeypatch):
    m = _explorer(monkeypatch, reachable=lambda goal: True, xy=(3.0, 1.0))
    assert not m.explore(here_if_off_map=True)
    # the first scan is made where the robot stands, without a drive, and only once: the next tries are
    # frontiers, each driven to before its scan
    assert m.drives[0] == "scan" and m.scan_origins[1] == (3.0, 1.0)
    assert all(isinstance(d, tuple) for d in m.drives[1::2]) and all(d == "scan" for d in m.drives[2::2])
    assert m.scans_done == m.drives.count("scan")


def test_a_frontier_scan_that_is_not_after_a_homing_never_scans_off_the_map(monkeypatch):
    # a failed homing can leave the robot off the free space with a poor estimate: the frontier scans it
    # asks for go to frontiers, not to where the robot stands
    m = _explorer(monkeypatch, reachable=lambda goal: True, xy=(3.0, 1.0))
    assert not m.explore()
    assert m.drives and isinstance(m.drives[0], tuple)  # a drive to a frontier before the first scan
    assert all(isinstance(d, tuple) for d in m.drives[0::2]) and all(d == "scan" for d in m.drives[1::2])


def test_a_frontier_drive_blocked_far_short_costs_no_scan_and_near_it_scans(monkeypatch):
    from service.mission.stages.scanning import SCAN_REACH_M

    # blocked 1.5 m short of each frontier: no scan where the robot stands, each frontier marked unreached
    far = _explorer(monkeypatch, reachable=None, blocked_at=lambda g: (g[0] - 1.5, g[1]))
    assert not far.explore()
    assert "scan" not in far.drives and far.scans_done == 0 and far.frontiers_unreachable == far.drives
    # blocked within SCAN_REACH_M of it: the scan is made there (it covers the frontier)
    near = _explorer(monkeypatch, reachable=None, blocked_at=lambda g: (g[0] - 0.5 * SCAN_REACH_M, g[1]))
    assert not near.explore()
    assert near.drives[1] == "scan" and near.scans_done == near.drives.count("scan") >= 1
    assert near.frontiers_unreachable == []


def test_a_frontier_drive_that_ends_lost_costs_no_scan(monkeypatch):
    # every drive ends at its frontier with a 0.5 m position sigma (over lost_sigma_m): the scan would place
    # its walls with that pose, so none is made and each frontier counts as not reached
    m = _explorer(monkeypatch, reachable=None, blocked_at=lambda g: g)
    returns = []
    m.return_to_reference = lambda: returns.append(len(m.drives)) or _robot_at(m, (0.5, 1.0))

    def drive_lost(goal):
        m.drives.append(goal)
        _robot_at(m, goal, sigma_m=1.5 * m.cfg.lost_sigma_m)
        return DriveOutcome.REACHED

    m.drive_to = drive_lost
    assert not m.explore()
    assert "scan" not in m.drives and m.scans_done == 0 and m.frontiers_unreachable == m.drives
    # and each next frontier drive starts from the reference, where the pose is known again
    assert len(m.drives) >= 2 and returns[:len(m.drives) - 1] == list(range(1, len(m.drives)))


def test_a_frontier_drive_from_a_known_pose_scans_as_before(monkeypatch):
    m = _explorer(monkeypatch, reachable=lambda goal: True)
    m.return_to_reference = lambda: pytest.fail("no return: the pose is known")
    assert not m.explore()
    assert m.drives[1] == "scan" and m.scans_done == m.drives.count("scan") >= 1


def test_no_frontier_reached_from_here_but_one_from_the_reference_returns_there_first(monkeypatch):
    # corridor: a frontier drive through a door ended on a free cell of its own, where the scan gave no map;
    # from there no frontier is reached, from the reference the scanned room's own frontier is
    m = _explorer(monkeypatch, reachable=lambda goal: True, xy=(3.05, 1.05))
    m.room.free[30, 10] = True
    m.scan_origins.append((3.05, 1.05))
    robot_estimate = m.ctx.estimate
    m.ctx.estimate = lambda key: ((np.array([0.5, 1.0, 0.0]), np.eye(3) * 1e-6) if key == REFERENCE
                                  else robot_estimate(key))
    assert m._frontier_goal(m.room) is None and m._frontier_goal(m.room, from_reference=True) is not None
    returns = []
    m.return_to_reference = lambda: returns.append(len(m.drives)) or _robot_at(m, (0.5, 1.0))
    assert m.frontier_left()
    m.explore()
    assert returns[:1] == [0]  # back to the reference before the first frontier drive
    assert isinstance(m.drives[0], tuple) and m.drives[0][0] < 2.0  # a frontier of the scanned room


def test_no_frontier_from_here_nor_from_the_reference_makes_no_return(monkeypatch):
    m = _explorer(monkeypatch, reachable=lambda goal: True, xy=(1.0, 1.0))
    m.room.unknown[:] = False  # everything mapped: no frontier anywhere
    m.return_to_reference = lambda: pytest.fail("no return: no frontier from the reference either")
    assert not m.frontier_left() and not m.explore() and m.drives == []
