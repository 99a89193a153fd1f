"""The planner levels a tilted camera over the bus before its mission (issue 7)."""

from __future__ import annotations

import math

from service.config import ServiceConfig
from service.nodes.runner import run_all

TILT_CALIB_TOL_DEG = 0.2


def test_planner_calibrates_the_mount_tilt_over_the_bus(tmp_path):
    cfg = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{
        "sim.world": "small", "sim.camera": "realistic", "planner.calibrate_tilt": True})
    out = run_all(cfg, mission="scripted", run_dir=tmp_path / "run", keep_open=True, frontend_compute="none",
                  report=False)
    try:
        planner = out.nodes.planner
        cal = planner.tilt_calibration
        true = out.nodes.robot.profile.camera
        assert cal is not None and cal.valid, cal
        assert abs(math.degrees(cal.pitch_rad - true.pitch_rad)) < TILT_CALIB_TOL_DEG
        assert abs(math.degrees(cal.roll_rad - true.roll_rad)) < TILT_CALIB_TOL_DEG
        # the mission's camera is the levelled one, not the driver's untilted calibration
        assert planner.ctx.camera.pitch_rad == cal.pitch_rad and planner.ctx.camera.roll_rad == cal.roll_rad
    finally:
        out.nodes.close()
