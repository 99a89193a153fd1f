"""A scan's recognised targets are homed onto from the scan origin (`ExcursionStage.face_room_hit`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from frontend.target_match import MatchLevel
from service.mission.drive import DriveOutcome
from service.mission.results import Detection
from service.mission.stages.excursion import ExcursionStage


class _Stage(ExcursionStage):
    def __init__(self, robot_xy, detections):
        self.pose = np.array([*robot_xy, 0.0])
        self.detections = detections
        self.ctx = SimpleNamespace(estimate=lambda key: (self.pose, np.eye(3)), pose_key="x9")
        self.calls = []

    def drive_to(self, goal_xy, heading_rad=None, tol_m=0.15):
        self.calls.append(("drive", tuple(goal_xy)))
        self.pose[:2] = goal_xy
        return DriveOutcome.REACHED

    def turn_to(self, heading_rad, measured=True):
        self.calls.append(("turn", heading_rad))


def _seen(tid, x, y):
    return Detection(target_id=tid, stop_index=0, heading_rad=0.5, score=1.0, level=MatchLevel.YES,
                     images_so_far=0, travel_so_far_m=0.0, pose_est=(x, y, 0.5), bearing_rad=0.0, dtheta_rad=0.0)


def test_the_second_target_of_a_scan_is_faced_from_the_scan_origin_not_from_the_reference():
    st = _Stage((0.0, 0.0), [_seen(5, -3.5, 3.5), _seen(6, -3.5, 3.5)])
    st.face_room_hit(6, 1.2)
    assert st.calls == [("drive", (-3.5, 3.5)), ("turn", 1.2)]


def test_at_the_origin_or_without_a_detection_the_robot_only_turns():
    st = _Stage((-3.4, 3.5), [_seen(5, -3.5, 3.5)])
    st.face_room_hit(5, 0.7)
    assert st.calls == [("turn", 0.7)]
    st = _Stage((0.0, 0.0), [_seen(5, -3.5, 3.5)])
    st.face_room_hit(7, 0.7)
    assert st.calls == [("turn", 0.7)]
