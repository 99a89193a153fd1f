"""`ArrivalsMixin.go_to_target` onto another node than T(i): a target measured afresh (`service.map_refresh`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from factors.measurements import NodeKey, NodeKind, target
from service.mission.arrivals import ArrivalsMixin
from service.mission.results import HomingKind


class _M(ArrivalsMixin):
    def __init__(self, poses):
        self.poses = poses
        self.ctx = SimpleNamespace(estimate=lambda k: (np.asarray(self.poses[k], float), np.eye(3))
                                   if k in self.poses else None)
        self.cfg = SimpleNamespace(homing_retries=2)
        self.target_features = {3: "features of 3"}
        self.approached, self.homed = [], []

    def approach(self, goal):
        self.approached.append(tuple(goal))

    def home_onto(self, kind, tid, features, node):
        self.homed.append((kind, tid, features, node))
        self.poses[node] = (5.0, 5.0, 0.0)  # the coincidence makes the node known
        return len(self.homed) > 1


def test_a_fresh_node_is_approached_at_the_target_until_the_estimator_holds_it():
    fresh = NodeKey(NodeKind.REFERENCE, 9)
    m = _M({target(3): (1.0, 2.0, 0.5)})
    assert m.go_to_target(3, fresh)
    assert m.approached == [(1.0, 2.0, 0.5), (1.0, 2.0, 0.5)]  # the estimate read once, before the drive
    assert m.homed == [(HomingKind.GRAPH, 3, "features of 3", fresh)] * 2
    assert m.go_to_target(3, fresh) and m.approached[-1] == (5.0, 5.0, 0.0)  # held now: its own estimate


def test_without_a_node_the_homing_goes_to_the_target_as_before():
    m = _M({target(3): (1.0, 2.0, 0.5)})
    m.homed.append(None)  # the first homing succeeds
    assert m.go_to_target(3) and m.homed[-1] == (HomingKind.GRAPH, 3, "features of 3", target(3))
    assert not _M({}).go_to_target(3)  # no estimate: nothing to drive to
