"""A failed arrival looks around before it approaches again (`ArrivalsMixin.arrive`), on simulator truth."""

from __future__ import annotations

import math

import numpy as np

from factors.measurements import REFERENCE, PoseCoincidence, PosePrior, target
from frontend.homing import home
from service.mission.config import MissionConfig
from service.mission.local_context import LocalMissionContext
from service.mission.mission_state import MissionState
from service.mission.results import HomingKind
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

ARRIVED_M = 0.03
"""the homing's goal tolerance plus the simulator's noise: within this of the target's true pose."""


def _turned_away(turn_deg: float):
    """`small`'s target 1 straight ahead 0.5 m off, the robot turned `turn_deg` away from it."""
    world = load_world(shipped_world_path("small"))
    sim = SimRobot(world, "ideal", seed=0)
    tx, ty, tth = next(t for t in world.targets if int(t[0]) == 1)[1:4]
    sim.teleport((tx - 0.5 * math.cos(tth), ty - 0.5 * math.sin(tth), tth + math.radians(turn_deg)))
    ctx = LocalMissionContext(sim)
    ctx.add(PosePrior(REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-6, 1e-6, 1e-8])))
    ctx.add(PoseCoincidence(ctx.pose_key, REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-8, 1e-8, 1e-10])))
    return sim, (tx, ty, tth), MissionState(ctx, MissionConfig())


def test_a_robot_facing_away_from_the_target_homes_onto_it_after_looking_around():
    sim, (tx, ty, tth), m = _turned_away(100.0)
    assert not home(m.drv, m.ctx.camera, m.target_features[1], m.cfg.homing).success  # out of view
    assert m.look_around_and_home(HomingKind.GRAPH, 1, target(1), m.target_features[1])
    x, y, th = sim.true_pose
    assert math.hypot(x - tx, y - ty) < ARRIVED_M
    assert abs(math.remainder(th - tth, 2 * math.pi)) < math.radians(2.0)
    assert m.homings[-1].kind is HomingKind.GRAPH and m.homings[-1].target_id == 1 and m.homings[-1].success


class _Arrivals(MissionState):
    """`arrive`'s order of attempts, with the drives and homings recorded instead of made."""

    def __init__(self, homings_ok, look_ok):
        self.cfg = MissionConfig()
        self.calls, self._homings_ok, self._look_ok = [], list(homings_ok), look_ok

    def approach(self, goal):
        self.calls.append("approach")

    def home_onto(self, kind, tid, features, node):
        self.calls.append("home")
        return self._homings_ok.pop(0)

    def look_around_and_home(self, kind, tid, node, features):
        self.calls.append("look around")
        return self._look_ok


def test_an_arrival_looks_around_once_between_its_two_approaches():
    pose = np.zeros(3)
    m = _Arrivals([False], look_ok=True)
    assert m.arrive(HomingKind.GRAPH, 1, target(1), pose, None) and m.calls == ["approach", "home", "look around"]
    m = _Arrivals([False, False], look_ok=False)
    assert not m.arrive(HomingKind.GRAPH, 1, target(1), pose, None)
    assert m.calls == ["approach", "home", "look around", "approach", "home"]
    m = _Arrivals([True], look_ok=False)
    assert m.arrive(HomingKind.GRAPH, 1, target(1), pose, None) and m.calls == ["approach", "home"]
