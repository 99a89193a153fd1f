"""The search's fallback pass (coverage exhausted, targets missing): a smaller cover over the stops so far."""

from __future__ import annotations

import logging
import re
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from factors.measurements import robot
from service.mission.drive import DriveOutcome
from service.mission.mission import MissionConfig
from service.mission.roommap import grid_from_segments
from service.mission.sic import analytic_sic
from service.mission.stages.search import SearchStage

RES_M = 0.1


def _box_room(w=3.0, h=2.0):
    walls = np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], float)
    return grid_from_segments(walls, [], (-0.2, -0.2, w + 0.2, h + 0.2), RES_M, 0.15, (w / 2, h / 2))


class _Search(SearchStage):
    """A search host on a 3 x 2 m room: drives teleport, no stop recognises the one target, no scans."""

    def __init__(self, cfg: MissionConfig):
        self.cfg = cfg
        self.room = _box_room()
        self.rng = np.random.default_rng(0)
        self.stops, self.pending_hits, self.pending_room_pairs = [], [], []
        self.target_features = {1: None}
        self.scans_done = cfg.max_scans
        self.drv = SimpleNamespace(images=0, travel_m=0.0)
        self.xy = (2.0, 1.5)
        self.ctx = SimpleNamespace(pose_key=robot(1), progress=lambda *a, **k: None,
                                   map_changed=lambda *a: None,
                                   estimate=lambda key: (np.array([*self.xy, 0.0]), np.eye(3) * 1e-6))

    def checkpoint(self, *a):
        pass

    def measure_drives(self, phase):
        pass

    def lost(self):
        return False

    def off_map(self):
        return False

    def frontier_left(self):
        return False

    def return_to_reference(self):
        self.xy = (2.0, 1.5)

    def drive_to(self, goal, *a, **k):
        self.xy = (float(goal[0]), float(goal[1]))
        return DriveOutcome.REACHED

    def run_stop(self, plan, not_found, stop_index):
        self.drv.images += len(plan.headings_rad)
        return [], len(plan.headings_rad)


def _search(cover, cfg: MissionConfig) -> list[tuple[int, float]]:
    """(stops so far, covered %) at each fallback pass of a search that finds nothing."""
    s = _Search(cfg)
    marks: list[tuple[int, float]] = []
    handler = logging.Handler(logging.INFO)

    def emit(rec):
        m = re.search(r"fallback pass \d \((\d+) % covered", rec.getMessage())
        if m:
            marks.append((len(s.stops), float(m.group(1))))

    handler.emit = emit
    log = logging.getLogger("service.mission.stages.search")
    level = log.level
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    try:
        s.search(cover)
    finally:
        log.removeHandler(handler)
        log.setLevel(level)
    return marks


def test_a_fallback_pass_keeps_what_the_smaller_cover_credits_the_stops_so_far():
    cfg = replace(MissionConfig(), max_stops=300)
    sic = analytic_sic()
    marks = _search(sic, cfg)
    assert len(marks) == 2, marks  # two fallback passes, then the planner gives up
    # each pass starts from the stops so far under its smaller cover, not from nothing
    assert all(covered > 5.0 for _, covered in marks), marks
    # so it fills the gaps: fewer stops than the same smaller cover needs from nothing
    s = cfg.fallback_sic_scale
    fresh = _search(replace(sic, u_axis=sic.u_axis * s, v_axis=sic.v_axis * s), cfg)
    assert marks[1][0] - marks[0][0] < fresh[0][0], (marks, fresh)
