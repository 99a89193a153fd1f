"""A stop's Maybe views are leads: the best one of a target not recognised Yes is homed from
(`ExcursionStage.run_stop`, `RoomScanStage.room_stop`), at most `maybe_leads_per_target` times per target."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from frontend.target_match import MatchLevel, TargetMatch
from service.mission.config import MissionConfig
from service.mission.coverage import StopPlan
from service.mission.results import Detection
from service.mission.stages import excursion
from service.mission.stages.excursion import ExcursionStage
from service.mission.stages.scanning import RoomScanStage


def _match(tid, level, inliers):
    rp = SimpleNamespace(bearing_valid=True, bearing_rad=0.1 * tid, dtheta_rad=-0.2)
    return TargetMatch(target_id=tid, score=float(inliers), level=level, num_inliers=inliers,
                       num_matches=2 * inliers, verified=True, relpose=rp)


class _Stage(RoomScanStage, ExcursionStage):
    """Image k of a stop is the integer k; `answers[(k, tid)]` is the matcher's level and inliers."""

    def __init__(self, answers, cfg=None):
        self.cfg = cfg or MissionConfig(relocalise=False)
        self.answers = answers
        self.image = -1
        self.detections: list[Detection] = []
        self.stops: list = []
        self.ctx = SimpleNamespace(estimate=lambda key: (np.array([1.0, 2.0, 0.0]), np.eye(3)), pose_key="x1")
        self.drv = SimpleNamespace(capture=self._capture, images=0, travel_m=0.0)
        self.matcher = SimpleNamespace(score_one=self._score)
        self.turns: list[float] = []

    def _capture(self):
        self.image += 1
        return self.image

    def _score(self, features, tid):
        level, inliers = self.answers.get((features, tid), (MatchLevel.NO, 0))
        return _match(tid, level, inliers)

    def turn_to(self, heading_rad, measured=True):
        self.turns.append(heading_rad)


@pytest.fixture(autouse=True)
def _image_is_its_features(monkeypatch):
    monkeypatch.setattr(excursion, "extract", lambda img: img)


def _plan():
    heads = tuple(math.radians(30.0 * k) for k in range(12))
    return StopPlan(1.0, 2.0, heads, (2.0,) * 12)


def test_the_best_maybe_view_of_a_stop_without_a_yes_is_its_lead():
    st = _Stage({(2, 3): (MatchLevel.MAYBE, 18), (5, 3): (MatchLevel.MAYBE, 22), (7, 4): (MatchLevel.MAYBE, 15)})
    out = st.run_stop(_plan(), {3, 4}, 0)
    assert out.hits == [] and out.images_taken == 12
    assert out.lead is not None and out.lead.target_id == 3 and out.lead.level is MatchLevel.MAYBE
    assert out.lead.heading_rad == pytest.approx(math.radians(150.0))
    assert out.lead.bearing_rad == pytest.approx(0.3) and out.lead.dtheta_rad == pytest.approx(-0.2)
    assert st.detections == []  # a lead counts once followed (`follow_lead`), not when seen


def test_a_yes_ends_the_stop_and_no_lead_is_kept():
    st = _Stage({(2, 3): (MatchLevel.MAYBE, 18), (4, 4): (MatchLevel.YES, 40)})
    out = st.run_stop(_plan(), {3, 4}, 0)
    assert out.hits == [4] and out.images_taken == 5 and out.lead is None
    assert [d.target_id for d in st.detections] == [4]


def test_a_target_whose_leads_were_followed_gives_none_and_zero_disables_them():
    answers = {(2, 3): (MatchLevel.MAYBE, 18)}
    st = _Stage(answers)
    used = Detection(target_id=3, stop_index=0, heading_rad=0.0, score=18.0, level=MatchLevel.MAYBE,
                     images_so_far=0, travel_so_far_m=0.0)
    st.detections = [used, used]
    assert st.run_stop(_plan(), {3}, 1).lead is None
    st.detections, st.image = [used], -1  # the same stop again, one lead used
    assert st.run_stop(_plan(), {3}, 1).lead.target_id == 3
    assert _Stage(answers, MissionConfig(relocalise=False, maybe_leads_per_target=0)).run_stop(
        _plan(), {3}, 0).lead is None
    # the coverage bench (search only, no homing) follows nothing
    assert _Stage(answers, MissionConfig(relocalise=False, home_on_targets=False)).run_stop(
        _plan(), {3}, 0).lead is None


def test_a_room_stop_gives_its_yes_targets_then_its_maybe_only_ones():
    st = _Stage({(1, 5): (MatchLevel.YES, 40), (2, 5): (MatchLevel.MAYBE, 20), (3, 6): (MatchLevel.MAYBE, 14),
                 (4, 6): (MatchLevel.MAYBE, 19)})
    pairs = [SimpleNamespace(heading_rad=math.radians(30.0 * k), features_a=k) for k in range(12)]
    room = SimpleNamespace(ray_distance=lambda x, y, h: 2.0)
    plan, hits = st.room_stop((0.5, 0.5), pairs, {5, 6, 7}, room)
    assert hits == [(5, pytest.approx(math.radians(30.0))), (6, pytest.approx(math.radians(120.0)))]
    assert [(d.target_id, d.level) for d in st.detections] == [(5, MatchLevel.YES), (6, MatchLevel.MAYBE)]
    assert st.detections[1].pose_est == pytest.approx((0.5, 0.5, math.radians(120.0)))
    assert len(plan.headings_rad) == 12 and st.stops == [plan]


@pytest.mark.parametrize("from_view, along_ray", [(True, False), (False, True), (False, False)])
def test_a_lead_is_homed_from_its_view_then_along_its_bearing(from_view, along_ray):
    st = _Stage({})
    lead = st.detection(_match(3, MatchLevel.MAYBE, 20), 4, 0.7, (1.0, 2.0, 0.7))
    calls = []
    st.target_features = {3: "features of target 3"}
    st.face_room_hit = lambda tid, h: calls.append(("face", tid, h))
    st.home_onto = lambda kind, tid, f, node: calls.append(("home", kind.value, tid, f)) or from_view
    st.home_via_ray = lambda tid: calls.append(("ray", tid)) or along_ray
    assert st.follow_lead(lead) is (from_view or along_ray)
    assert st.detections == [lead] and st.leads_left(3)  # one of two used
    want = [("face", 3, 0.7), ("home", "target", 3, "features of target 3")]
    assert calls == (want if from_view else want + [("ray", 3)])
    st.follow_lead(lead)
    assert not st.leads_left(3)
