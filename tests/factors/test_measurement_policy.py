"""`factors.policy`: one table of sigma floors per measurement source, applied by the adapters every producer calls."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from factors.measurements import MeasurementError, robot, target
from factors.policy import (
    MEASUREMENT_FLOORS,
    MeasurementPolicy,
    MeasurementSource,
    SigmaFloor,
    coincidence_measurement,
    relative_pose_measurement,
    rotation_measurement,
)
from frontend.geometry.relpose import PlanarAlternative, RelativePoseResult

A, B = robot(1), robot(2)
MISSION_DIR = Path(__file__).resolve().parents[2] / "service" / "mission"
RELPOSE_SOURCES = [s for s in MeasurementSource if s is not MeasurementSource.HOMING]


def _estimate(sigma_bearing_rad: float, sigma_dtheta_rad: float, correlation: float = 0.3,
              bearing_rad: float = 0.4, dtheta_rad: float = -0.2) -> RelativePoseResult:
    return RelativePoseResult(valid=True, reason="", bearing_rad=bearing_rad, dtheta_rad=dtheta_rad,
                              sigma_bearing_rad=sigma_bearing_rad, sigma_dtheta_rad=sigma_dtheta_rad,
                              correlation=correlation, bearing_valid=True, inliers=np.arange(50), num_inliers=50,
                              model="planar")


def test_every_source_has_one_row():
    assert set(MEASUREMENT_FLOORS) == set(MeasurementSource)


@pytest.mark.parametrize("source", RELPOSE_SOURCES, ids=lambda s: s.value)
def test_an_estimate_tighter_than_its_source_floor_is_floored_to_the_table(source):
    fl = MEASUREMENT_FLOORS[source]
    m = relative_pose_measurement(A, B, _estimate(1e-7, 1e-7), source, use_bearing=True)
    assert m.sigma_dtheta_rad == fl.dtheta_rad
    assert m.sigma_bearing_rad == max(fl.bearing_rad, 1e-7)
    assert (m.bearing_rad, m.dtheta_rad, m.correlation, m.bearing_valid) == (0.4, -0.2, 0.3, True)
    r = rotation_measurement(A, B, 0.5, 1e-7, source)
    assert (r.dtheta_rad, r.sigma_dtheta_rad, r.bearing_valid) == (0.5, fl.dtheta_rad, False)


@pytest.mark.parametrize("source", RELPOSE_SOURCES, ids=lambda s: s.value)
def test_an_estimate_looser_than_its_floor_keeps_its_own_sigmas_exactly(source):
    est = _estimate(0.0731, 0.0417)
    m = relative_pose_measurement(A, B, est, source, use_bearing=True)
    assert (m.sigma_bearing_rad, m.sigma_dtheta_rad) == (est.sigma_bearing_rad, est.sigma_dtheta_rad)


def test_without_the_bearing_only_dtheta_counts_and_a_plane_solution_stands_in_for_the_estimate():
    src = MeasurementSource.ROOM_SCAN_HEADING_LINK
    m = relative_pose_measurement(A, B, _estimate(1e-7, 1e-7), src, use_bearing=False)
    assert (m.bearing_rad, m.sigma_bearing_rad, m.correlation, m.bearing_valid) == (0.0, 1.0, 0.0, False)
    assert m.sigma_dtheta_rad == math.radians(0.5)
    alt = PlanarAlternative(bearing_rad=-0.05, dtheta_rad=0.01, sigma_bearing_rad=0.1, sigma_dtheta_rad=0.2,
                            correlation=1.0, num_inliers=40)
    m = relative_pose_measurement(A, B, alt, MeasurementSource.DRIVE_VO_LEG, use_bearing=True)
    assert (m.bearing_rad, m.dtheta_rad, m.correlation) == (-0.05, 0.01, 0.99)
    assert m.sigma_dtheta_rad == pytest.approx(0.2)


def test_a_non_finite_estimate_is_refused():
    with pytest.raises(MeasurementError, match="sigma_dtheta_rad must be a finite number"):
        relative_pose_measurement(A, B, _estimate(0.1, math.nan), MeasurementSource.STOP_RELOC_KEYFRAME, True)


def test_a_policy_can_replace_the_table():
    policy = MeasurementPolicy({**MEASUREMENT_FLOORS, MeasurementSource.DRIVE_VO_TURN: SigmaFloor(dtheta_rad=0.25)})
    assert rotation_measurement(A, B, 0.1, 1e-3, MeasurementSource.DRIVE_VO_TURN, policy).sigma_dtheta_rad == 0.25


def test_a_homing_residual_gets_the_source_variance_and_a_stand_in_for_a_broken_covariance():
    add = np.diag(MEASUREMENT_FLOORS[MeasurementSource.HOMING].coincidence_var)
    m = coincidence_measurement(A, target(3), (0.01, -0.02, 0.003), np.zeros((3, 3)))
    np.testing.assert_allclose(m.covariance_matrix, add, rtol=1e-12, atol=1e-18)
    assert (m.dx_m, m.dy_m, m.dtheta_rad) == (0.01, -0.02, 0.003)
    m = coincidence_measurement(A, target(3), (0.0, 0.0, 0.0), np.full((3, 3), math.nan))
    np.testing.assert_allclose(m.covariance_matrix, np.diag([1e-4, 1e-4, 1e-5]) + add, rtol=1e-12)


def test_no_mission_producer_builds_a_relative_pose_or_floors_a_sigma_itself():
    """The table is the only place floors live: producers go through the adapters."""
    offenders = []
    for p in sorted(MISSION_DIR.rglob("*.py")):
        text = p.read_text()
        for pat in (r"\bRelativePose\(", r"RelativePose\.from_estimate", r"min_sigma", r"SIGMA_FLOOR\w* = \d"):
            if re.search(pat, text):
                offenders.append(f"{p.relative_to(MISSION_DIR)}: {pat}")
    assert offenders == []
