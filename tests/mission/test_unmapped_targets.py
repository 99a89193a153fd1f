"""Targets found in unknown space (seen through a doorway) are recognised as unmapped (mission.map_found_targets)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from factors.measurements import target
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
