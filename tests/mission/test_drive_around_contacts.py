"""`_Mission.drive_to` plans around a bump the map cannot take instead of driving into it again."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from frontend.driver import MotionReport
from service.mission.mission import MissionConfig, _Mission
from service.mission.roommap import RoomMap

RES_M = 0.05
# 4 m x 3 m, a wall at x = 2 m with two doors (centre-free gaps): the near one at y = 1.0 m, the far one at 2.3 m
WALL_X_M = (1.95, 2.05)
DOORS_Y_M = ((0.85, 1.15), (2.15, 2.45))
HIDDEN_POST = ((1.8, 2.2), (0.85, 1.15))  # an obstacle in the near door that the map does not have


def _room() -> RoomMap:
    nx, ny = int(4.0 / RES_M), int(3.0 / RES_M)
    x = (np.arange(nx) + 0.5) * RES_M
    y = (np.arange(ny) + 0.5) * RES_M
    X, Y = np.meshgrid(x, y, indexing="ij")
    wall = (X > WALL_X_M[0]) & (X < WALL_X_M[1])
    door = np.zeros_like(wall)
    for y0, y1 in DOORS_Y_M:
        door |= (Y > y0) & (Y < y1)
    free = ~(wall & ~door)
    return RoomMap(np.zeros((0, 4)), np.zeros((0, 2)), free, np.zeros_like(free), 0.0, 0.0, RES_M, np.zeros((0, 3)))


class _Robot:
    """Drives straight legs; stops at the hidden post (blocked) like the simulator's bump."""

    def __init__(self, pose):
        self.pose = np.array(pose, float)
        self.bumps = 0

    def _in_post(self, x, y):
        (x0, x1), (y0, y1) = HIDDEN_POST
        return x0 <= x <= x1 and y0 <= y <= y1

    def move(self, beta, dist):
        self.pose[2] = math.remainder(self.pose[2] + beta, 2 * math.pi)
        c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
        steps = max(1, int(dist / 0.01))
        for k in range(1, steps + 1):
            x, y = self.pose[0] + c * dist / steps, self.pose[1] + s * dist / steps
            if self._in_post(x, y):
                self.bumps += 1
                return MotionReport(beta, dist * (k - 1) / steps, 1e-3, 1e-3, True)
            self.pose[:2] = (x, y)
        return MotionReport(beta, dist, 1e-3, 1e-3, False)


def _mission(robot: _Robot, sigma_m: float):
    """The mission's drive over a fake robot whose estimate is its true pose with position sigma `sigma_m`."""
    cov = np.diag([sigma_m ** 2, sigma_m ** 2, 1e-6])
    ctx = SimpleNamespace(pose_key="x", estimate=lambda key: (robot.pose.copy(), cov))
    m = SimpleNamespace(room=_room(), cfg=MissionConfig(), ctx=ctx, vo=None, drv=robot)
    m._move = robot.move
    m._mark_blocked = lambda wp: _Mission._mark_blocked(m, wp)
    m.turn_to = lambda heading, measured=True: None
    return m


def test_a_bump_the_map_takes_closes_the_door_and_the_next_path_takes_the_other():
    robot = _Robot((1.0, 1.0, 0.0))
    m = _mission(robot, 0.01)
    assert _Mission.drive_to(m, (3.0, 1.0))
    assert robot.bumps == 1 and math.hypot(robot.pose[0] - 3.0, robot.pose[1] - 1.0) < 0.15


def test_a_bump_the_map_cannot_take_sends_the_next_path_around_the_contact():
    """Lost (position sigma above `lost_sigma_m`): the bump leaves the map as it is; the same path would
    bump again (the code before this test did, 4 times), the next one goes through the far door."""
    robot = _Robot((1.0, 1.0, 0.0))
    m = _mission(robot, 2.0 * MissionConfig().lost_sigma_m)
    free_before = m.room.free.copy()
    assert _Mission.drive_to(m, (3.0, 1.0))
    assert robot.bumps == 1 and math.hypot(robot.pose[0] - 3.0, robot.pose[1] - 1.0) < 0.15
    assert np.array_equal(m.room.free, free_before)  # the contact's disc was for that drive only


def test_no_path_around_the_contact_gives_up_instead_of_bumping_again():
    robot = _Robot((1.0, 1.0, 0.0))
    m = _mission(robot, 2.0 * MissionConfig().lost_sigma_m)
    # the far door closed: only the near one (with the hidden post) joins the two rooms
    y0, y1 = DOORS_Y_M[1]
    i0, i1 = int(WALL_X_M[0] / RES_M), int(math.ceil(WALL_X_M[1] / RES_M))
    m.room.free[i0:i1, int(y0 / RES_M):int(math.ceil(y1 / RES_M))] = False
    assert not _Mission.drive_to(m, (3.0, 1.0))
    assert robot.bumps == 1
