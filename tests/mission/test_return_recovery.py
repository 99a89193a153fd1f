"""`ArrivalsMixin.return_to_reference` when the reference is not reached and no known pose is in view."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from factors.measurements import REFERENCE
from service.mission.arrivals import ArrivalsMixin
from service.mission.reloc import RelocReport
from service.mission.results import HomingKind


class _Lost(ArrivalsMixin):
    """A robot whose homings onto the reference fail until `fixed`; the recovery turn recognises nothing
    and links `keyframe_links` of its images to keyframes (which fixes the estimate when > 0)."""

    def __init__(self, keyframe_links: int):
        self.ctx = SimpleNamespace(estimate=lambda k: (np.zeros(3), np.eye(3)) if k == REFERENCE else None,
                                   progress=lambda *a, **k: None, camera=None)
        self.cfg = SimpleNamespace(homing_retries=2, recover_by_recognition=True, relocalise=True,
                                   target_thresholds=None, relpose=None)
        self.ref_key, self.ref_features, self.target_features = REFERENCE, "reference features", {}
        self.reloc = SimpleNamespace(reports=[])
        self.keyframe_links, self.fixed, self.approaches = keyframe_links, False, 0

    def approach(self, goal):
        self.approaches += 1

    def home_onto(self, kind, tid, features, node):
        return self.fixed

    def scan_and_home(self, known, matcher, kind, reloc=None):
        assert kind is HomingKind.RECOVER and reloc is self.reloc
        reloc.reports.append(RelocReport(0, self.keyframe_links, self.keyframe_links, 0.0, "ok"))
        self.fixed = self.keyframe_links > 0
        return None


def test_keyframe_links_on_the_recovery_turn_earn_a_second_approach(monkeypatch):
    monkeypatch.setattr("service.mission.arrivals.known_matcher", lambda *a, **k: None)
    m = _Lost(keyframe_links=5)
    assert m.return_to_reference()
    assert m.approaches == 3  # two tries, the turn, one more try with the fixed estimate


def test_a_recovery_turn_that_links_nothing_ends_the_return(monkeypatch):
    monkeypatch.setattr("service.mission.arrivals.known_matcher", lambda *a, **k: None)
    m = _Lost(keyframe_links=0)
    assert not m.return_to_reference()
    assert m.approaches == 2


class _Turning(ArrivalsMixin):
    """A robot that sees nothing it knows on its 12 images; `reloc` records what it is given."""

    def __init__(self):
        self.k = 0
        self.ctx = SimpleNamespace(pose_key="x0")
        self.drv = SimpleNamespace(capture=self._capture, move=lambda beta, d: None)

    def _capture(self):
        self.k += 1
        self.ctx.pose_key = f"x{self.k}"
        return np.zeros((8, 8), np.uint8)


def test_the_recovery_turn_gives_its_twelve_images_to_the_keyframe_relocaliser(monkeypatch):
    monkeypatch.setattr("service.mission.arrivals.extract", lambda img: f"features {img.shape}")
    given = []
    reloc = SimpleNamespace(relocalise=lambda shots, images: given.append((shots, images)))
    m = _Turning()
    matcher = SimpleNamespace(match=lambda f: [])
    assert m.scan_and_home({}, matcher, HomingKind.RECOVER, reloc) is None
    (shots, images), = given
    assert [k for k, _ in shots] == [f"x{i}" for i in range(1, 13)] and len(images) == 12
    assert m.scan_and_home({}, matcher, HomingKind.RECOVER) is None and len(given) == 1  # navigation: none
