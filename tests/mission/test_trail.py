"""Drives plan over the trail too: cells the robot's centre crossed, well localised (`CountingDriver.trail`,
`RoomMap.with_trail`, `DriveMixin.planning_room`)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from service.mission.config import MissionConfig
from service.mission.drive import CountingDriver, DriveMixin, DriveOutcome
from service.mission.roommap import RoomMap

TRAIL = [(1.0, 1.5, 2.0, 1.5), (2.0, 1.5, 3.2, 1.5)]
"""from the robot's pocket (x 0.8-1.2 m) to the goal's (x 3.0-3.5 m), through a gap the scans left unknown"""


def _pockets() -> RoomMap:
    # a 4 x 3 m grid at 0.1 m: only two pockets are free, 2 m apart along y = 1.3-1.7 m
    free = np.zeros((40, 30), bool)
    free[8:12, 13:17] = True
    free[30:35, 13:17] = True
    return RoomMap(walls=np.zeros((0, 4)), obstacle_points=np.zeros((0, 2)), free=free, occupied=np.zeros_like(free),
                   origin_x_m=0.0, origin_y_m=0.0, resolution_m=0.1, points=np.zeros((0, 3)),
                   evidence=np.zeros_like(free))


def test_the_trail_joins_the_free_space_it_crossed_and_nothing_else():
    room = _pockets()
    assert room.plan_path((1.0, 1.5), (3.2, 1.5)) is None
    with_trail = room.with_trail(TRAIL)
    path = with_trail.plan_path((1.0, 1.5), (3.2, 1.5))
    assert path is not None and path[-1] == (3.2, 1.5)
    opened = with_trail.free & ~room.free
    assert opened.any() and set(np.nonzero(opened)[1]) == {15}  # the cells of y = 1.5-1.6 m only
    assert not room.free[20, 15]  # the map itself is unchanged
    assert room.with_trail([]) is room


def test_the_trail_never_opens_evidence_or_its_margin_a_bump_closed_cell_or_a_futile_contact():
    for block in ("evidence", "post", "bump", "futile"):
        room = _pockets()
        if block == "evidence":
            room.evidence[20, 15] = True  # the scans saw a wall where the estimate had the robot
        elif block == "post":
            room.occupied[20, 17] = True  # a post 0.2 m beside the trail: its margin stays closed
        elif block == "bump":
            room.free[18:23, 15] = True
            assert room.mark_blocked(1.75, 1.4, 0.0) > 0  # contact at (2.0, 1.4): closes the trail's cell above
            assert room.bump_closed[20, 15] and not room.occupied[20, 15]
        else:
            room.futile_bumps_m.append((2.05, 1.55))
        assert room.with_trail(TRAIL).plan_path((1.0, 1.5), (3.2, 1.5)) is None, block


class _Ctx:
    """The estimate is the commanded motion's result, with a position sigma `sigma_m`."""

    def __init__(self, sigma_m: float):
        self.pose = np.array([1.0, 1.5, 0.0])
        self.sigma_m = sigma_m
        self.pose_key = "x0"

    def estimate(self, key):
        return self.pose.copy(), np.diag([self.sigma_m ** 2, self.sigma_m ** 2, 1e-4])

    def move(self, beta_rad, dist_m):
        th = self.pose[2] + beta_rad
        self.pose = np.array([self.pose[0] + dist_m * math.cos(th), self.pose[1] + dist_m * math.sin(th), th])
        return SimpleNamespace(blocked=False, dist_m=dist_m, beta_rad=beta_rad)


def test_the_driver_keeps_travels_it_knows_the_ends_of():
    drv = CountingDriver(_Ctx(0.05), trail_sigma_m=0.1)
    drv.move(0.0, 1.0)
    drv.move(0.5, 0.0)  # a turn crosses nothing
    assert drv.trail == [(1.0, 1.5, 2.0, 1.5)] and drv.travel_m == 1.0
    lost = CountingDriver(_Ctx(0.3), trail_sigma_m=0.1)
    lost.move(0.0, 1.0)
    assert lost.trail == []
    assert CountingDriver(_Ctx(0.05)).trail == []  # no bound: no trail


class _Drives(DriveMixin):
    def __init__(self, trail):
        ctx = _Ctx(0.05)
        self.init_drive_state(ctx, MissionConfig(), CountingDriver(ctx, 0.1), _pockets())
        self.drv.trail = list(trail)
        self.ctx.progress = lambda *a, **k: None


def test_a_drive_plans_over_its_trail():
    assert _Drives([]).drive_to((3.2, 1.5)) is DriveOutcome.NO_PATH
    robot = _Drives(TRAIL)
    assert robot.drive_to((3.2, 1.5)) is DriveOutcome.REACHED
    assert math.hypot(robot.ctx.pose[0] - 3.2, robot.ctx.pose[1] - 1.5) < 0.15
