"""`drive_to` says how a drive ended: reached, blocked, or no path; a futile bump is sidestepped."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np

from factors.measurements import robot as robot_key
from service.mission.config import MissionConfig
from service.mission.drive import DriveMixin, DriveOutcome
from service.mission.roommap import RoomMap, grid_from_segments
from visnav.se2 import wrap_angle

WALLS = np.array([[0, 0, 4, 0], [4, 0, 4, 3], [4, 3, 0, 3], [0, 3, 0, 0]], float)


class _Drives(DriveMixin):
    """The drive state (`DRIVE_STATE`) over a room map, a pose estimate that is the commanded motion's
    result, and the robot itself as the driver (subclasses move)."""

    def __init__(self, room: RoomMap, pose: tuple[float, float, float]):
        self.cfg = MissionConfig()
        self.room = room
        self.vo = None
        self.unpassed_bumps_m = []
        self.trail_from_index = None
        self.pose = np.array(pose, float)
        self.ctx = SimpleNamespace(pose_key="x1", estimate=lambda key: (self.pose.copy(), np.eye(3) * 1e-4),
                                   progress=lambda *a, **k: None)
        self.drv = self


class _Robot(_Drives):
    """A robot on a 4 m x 3 m room map that moves exactly as told, except into an unmapped wall at x = `wall_x_m`."""

    def __init__(self, wall_x_m: float = math.inf):
        radius_m = MissionConfig().room.robot_radius_m
        super().__init__(grid_from_segments(WALLS, [], (0.0, 0.0, 4.0, 3.0), 0.1, radius_m, (1.0, 1.5)),
                         (1.0, 1.5, 0.0))
        self.wall_x_m = wall_x_m
        self.moves = 0

    def move(self, beta_rad: float, dist_m: float):
        self.moves += 1
        th = self.pose[2] + beta_rad
        step = dist_m
        x_end = self.pose[0] + dist_m * math.cos(th)
        blocked = x_end > self.wall_x_m - self.cfg.room.robot_radius_m
        if blocked:
            step = max(0.0, (self.wall_x_m - self.cfg.room.robot_radius_m - self.pose[0]) / max(math.cos(th), 1e-9))
        self.pose = np.array([self.pose[0] + step * math.cos(th), self.pose[1] + step * math.sin(th), th])
        return SimpleNamespace(blocked=blocked, dist_m=step)


def test_a_clear_drive_is_reached():
    robot = _Robot()
    assert robot.drive_to((3.0, 1.5)) is DriveOutcome.REACHED
    assert math.hypot(robot.pose[0] - 3.0, robot.pose[1] - 1.5) < 0.15


def test_a_drive_that_bumps_on_every_attempt_is_blocked_not_reached():
    # an unmapped wall across the whole room at x = 2.5 m: every plan to x = 3.5 m ends in a bump
    robot = _Robot(wall_x_m=2.5)
    assert robot.drive_to((3.5, 1.5), heading_rad=0.0) is DriveOutcome.BLOCKED
    assert robot.pose[0] < 2.5


def _two_pockets() -> _Robot:
    """The map's free space: a pocket round the robot at (1.0, 1.5) and one round (3.2, 1.5), 2 m apart."""
    robot = _Robot()
    robot.room.free[:, :] = False
    robot.room.free[8:12, 13:17] = True
    robot.room.free[30:35, 13:17] = True
    return robot


def test_a_goal_off_the_map_with_no_way_there_is_no_path():
    robot = _two_pockets()
    assert robot.drive_to((3.2, 1.5)) is DriveOutcome.NO_PATH
    assert robot.moves == 0


def _came_from_the_other_pocket(sigma_m: float) -> _Robot:
    """`_two_pockets`, the robot having driven from (3.2, 1.5) to (1.0, 1.5) with a position sigma of
    `sigma_m` along the way (X(0) .. X(2)), a mission's drive state (it takes the driven trail)."""
    robot = _two_pockets()
    trail = {0: (3.2, 1.5), 1: (2.1, 1.5)}
    cov = np.diag([sigma_m ** 2, sigma_m ** 2, 1e-4])

    def estimate(key):
        if key.index in trail:
            return np.array([*trail[key.index], math.pi]), cov
        return robot.pose.copy(), np.eye(3) * 1e-4

    robot.ctx = SimpleNamespace(pose_key=robot_key(2), estimate=estimate, progress=lambda *a, **k: None)
    robot.trail_from_index = 0
    return robot


def test_a_drive_with_no_path_takes_the_trail_the_robot_came_by():
    """three_rooms: a homing took the robot through a door the scans had not freed; every drive back had
    no path."""
    robot = _came_from_the_other_pocket(sigma_m=0.05)
    assert robot.drive_to((3.2, 1.5)) is DriveOutcome.REACHED
    assert math.hypot(robot.pose[0] - 3.2, robot.pose[1] - 1.5) < 0.15
    assert robot.room.is_free(2.1, 1.55) and robot.trail_from_index == 2
    # taken once: the same poses free nothing the next time
    assert robot._open_trail() == 0


def test_a_trail_driven_with_an_uncertain_pose_frees_nothing():
    robot = _came_from_the_other_pocket(sigma_m=0.3)
    assert robot.drive_to((3.2, 1.5)) is DriveOutcome.NO_PATH
    assert robot.moves == 0 and not robot.room.is_free(2.1, 1.55)


class _OffsetRobot(_Drives):
    """A 4 m x 3 m room split at x = 1.8-2.2 m by a wall with a door whose free centres are y = 1.45-1.65 m
    (the map keeps one cell of it, y = 1.5-1.6 m); the robot truly stands `offset_y_m` beside its estimate."""

    def __init__(self, offset_y_m: float):
        free = np.zeros((40, 30), bool)
        free[2:38, 2:28] = True
        free[18:22, :] = False
        free[18:22, 15] = True
        evidence = np.zeros_like(free)
        evidence[19:21, :] = True  # the scans saw the wall, not the door
        evidence[19:21, 14:17] = False
        super().__init__(RoomMap(walls=np.zeros((0, 4)), obstacle_points=np.zeros((0, 2)), free=free,
                                 occupied=~free, origin_x_m=0.0, origin_y_m=0.0, resolution_m=0.1,
                                 points=np.zeros((0, 3)), evidence=evidence), (1.0, 1.55, 0.0))
        self.offset_y_m = offset_y_m
        self.bumps = 0

    @staticmethod
    def _allowed(x: float, y_true: float) -> bool:
        return not (1.8 <= x <= 2.2) or 1.45 <= y_true <= 1.65

    def move(self, beta_rad: float, dist_m: float):
        th = self.pose[2] + beta_rad
        done = 0.0
        for s in np.linspace(0.0, dist_m, max(2, int(dist_m / 0.005) + 1))[1:]:
            x, y = self.pose[0] + s * math.cos(th), self.pose[1] + s * math.sin(th)
            if not self._allowed(x, y + self.offset_y_m):
                break
            done = s
        blocked = done < dist_m - 1e-9
        self.bumps += blocked
        self.pose = np.array([self.pose[0] + done * math.cos(th), self.pose[1] + done * math.sin(th), th])
        return SimpleNamespace(blocked=blocked, dist_m=done)


def test_a_futile_bump_at_a_door_post_is_passed_by_a_sidestep():
    # the estimate is 0.12 m off, the door leaves 0.1 m: the planned leg hits the post, the map cannot
    # close the door's last cell, and the leg shifted 0.1 m right gets through
    robot = _OffsetRobot(offset_y_m=0.12)
    assert robot.drive_to((3.0, 1.55)) is DriveOutcome.REACHED
    assert robot.pose[0] > 2.2 and robot.bumps >= 2
    assert robot.room.futile_bumps_m


def test_a_door_the_robot_is_aligned_with_needs_no_sidestep():
    robot = _OffsetRobot(offset_y_m=0.0)
    assert robot.drive_to((3.0, 1.55)) is DriveOutcome.REACHED
    assert robot.bumps == 0


def test_a_post_no_sidestep_passes_is_blocked_once_and_not_sidestepped_again():
    # 0.35 m off: no offset of 0.1 or 0.2 m reaches the door; the drive ends after the first futile bump
    # (a new plan would be the same leg), and the next drive there does not try the sidesteps again
    robot = _OffsetRobot(offset_y_m=0.35)
    assert robot.drive_to((3.0, 1.55)) is DriveOutcome.BLOCKED
    first = robot.bumps
    assert len(robot.unpassed_bumps_m) == 1 and first == 1 + len(robot.cfg.sidestep_offsets_m)
    assert robot.drive_to((3.0, 1.55)) is DriveOutcome.BLOCKED
    assert robot.bumps == first + 1


def test_a_passage_nothing_gets_past_twice_is_closed_when_the_robot_knows_where_it_is():
    # l_room: the map's free space leaked through a wall; every stop planned beyond ended in the same
    # bump. The second futile bump there closes the passage, and the far side is no longer planned to.
    robot = _OffsetRobot(offset_y_m=0.35)
    assert robot.drive_to((3.0, 1.55)) is DriveOutcome.BLOCKED
    assert robot.drive_to((3.0, 1.55)) is DriveOutcome.BLOCKED
    bumps = robot.bumps
    assert robot.drive_to((3.0, 1.55)) is DriveOutcome.NO_PATH
    assert robot.bumps == bumps


def test_a_robot_beyond_a_closed_passage_reopens_it():
    # cluttered: after the passage was closed, a homing took the robot through it to a target beyond; every
    # later drive from there had no path. The robot got there: the passage the map closed is reopened
    robot = _OffsetRobot(offset_y_m=0.35)
    for _ in range(2):
        assert robot.drive_to((3.0, 1.55)) is DriveOutcome.BLOCKED
    assert robot.room.plan_path((1.0, 1.55), (3.0, 1.55)) is None and len(robot.room.closed_passages) == 1
    robot.pose, robot.offset_y_m = np.array([3.0, 1.55, math.pi]), 0.0  # homed onto a target beyond the door
    assert robot.drive_to((1.0, 1.55)) is DriveOutcome.REACHED
    assert robot.room.closed_passages == [] and robot.room.plan_path((3.0, 1.55), (1.0, 1.55)) is not None


def test_no_passage_is_reopened_where_none_was_closed():
    robot = _two_pockets()
    assert robot.room.reopen_passage((1.0, 1.5), (3.2, 1.5)) == 0
    assert robot.drive_to((3.2, 1.5)) is DriveOutcome.NO_PATH


def test_a_lost_robot_does_not_close_a_passage():
    # the same bumps with a position sigma of 0.2 m: the passage may be a real door the estimate misses
    robot = _OffsetRobot(offset_y_m=0.35)
    robot.ctx.estimate = lambda key: (robot.pose.copy(), np.diag([0.04, 0.04, 1e-4]))
    for _ in range(3):
        assert robot.drive_to((3.0, 1.55)) is DriveOutcome.BLOCKED


def test_a_passage_back_to_the_frame_origin_is_never_closed():
    # three_rooms: the robot, 0.1 m from its estimate, bumped a post of the map's only door back to the room
    # of the origin, and closing it there cut the reference off. The robot came from the origin's side:
    # however often it bumps, the door stays in the map
    robot = _OffsetRobot(offset_y_m=0.35)
    robot.pose = np.array([3.0, 1.55, math.pi])
    for _ in range(3):
        assert robot.drive_to((1.0, 1.55)) is DriveOutcome.BLOCKED
    assert robot.room.plan_path((3.0, 1.55), (1.0, 1.55)) is not None


def _divider_room() -> _Robot:
    """The 4 m x 3 m room with a divider at x = 2.0-2.2 m (scan evidence) from y = 0.6 m up, its free space
    closed 0.2 m round it (the planning radius), and bumps' closed cells west of it at x = 1.4-1.8 m,
    y = 1.0-2.0 m: the free cell nearest a goal just west of the divider lies east of it."""
    robot = _Robot()
    evidence = np.zeros_like(robot.room.free)
    evidence[20:22, 6:] = True
    robot.room = dataclasses.replace(robot.room, evidence=evidence)
    robot.room.free[18:24, 6:] = False
    robot.room.free[14:18, 10:20] = False
    return robot


def test_a_goal_off_the_map_beside_a_divider_ends_on_its_own_side():
    robot = _divider_room()
    goal = (1.95, 1.5)  # 0.5 m from the free cells east of the divider, 0.59 m from those west of it
    assert not robot.room.is_free(*goal)
    assert robot.drive_to(goal) is DriveOutcome.OFF_MAP
    assert robot.pose[0] < 2.0, "the robot crossed to the divider's other side"
    assert math.hypot(robot.pose[0] - goal[0], robot.pose[1] - goal[1]) < 0.7


def test_an_approach_stands_off_on_the_poses_side_of_a_divider():
    # a pose facing west, its back to the divider: 0.5 m behind it lies east of the divider, on free space
    robot = _divider_room()
    pose = np.array([1.92, 1.5, math.pi])
    assert robot.room.is_free(pose[0] + 0.5, pose[1])
    robot.approach(pose)
    assert robot.pose[0] < 2.0 and abs(wrap_angle(robot.pose[2] - math.pi)) < 1e-6


def _robot_in_a_pocket(wall_x_m: float = math.inf) -> _Robot:
    """The robot at x = 2.45 m on cells its bumps closed, behind wall evidence at x = 2.0-2.2 m that runs the
    room's whole height: no hop onto the free space (x < 1.8 m) is clear. The robot meets a real wall at
    `wall_x_m`; without one, the evidence between the robot and the free space is the estimate's error."""
    robot = _Robot(wall_x_m=wall_x_m)
    evidence = np.zeros_like(robot.room.free)
    evidence[20:22, :] = True
    robot.room = dataclasses.replace(robot.room, evidence=evidence)
    robot.room.free[18:, :] = False
    robot.pose = np.array([2.45, 1.5, 0.0])
    return robot


def test_an_estimate_off_the_map_with_no_clear_hop_drives_a_plain_one():
    robot = _robot_in_a_pocket()
    assert robot.room.join_cell(2.45, 1.5) is None
    assert robot.drive_to((1.0, 1.5)) is DriveOutcome.REACHED
    assert math.hypot(robot.pose[0] - 1.0, robot.pose[1] - 1.5) < 0.15


def test_plain_hops_that_all_bump_leave_no_path_and_the_map_as_it_was():
    # a robot walled in where it stands: every hop bumps at once
    robot = _robot_in_a_pocket(wall_x_m=-math.inf)
    free, occupied = robot.room.free.copy(), robot.room.occupied.copy()
    assert robot.drive_to((1.0, 1.5)) is DriveOutcome.NO_PATH
    assert 1 <= robot.moves <= 8
    assert (robot.room.free == free).all() and (robot.room.occupied == occupied).all()
