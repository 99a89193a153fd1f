"""The planner levels a tilted camera over the bus before its mission."""

from __future__ import annotations

import math

import pytest

from service.config import ServiceConfig
from service.nodes.runner import run_all

TILT_CALIB_TOL_DEG = 0.2


@pytest.mark.slow
def test_planner_calibrates_the_mount_tilt_over_the_bus(tmp_path):
    cfg = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{
        "sim.world": "small", "sim.camera": "realistic", "planner.calibrate_tilt": True})
    out = run_all(cfg, mission="scripted", run_dir=tmp_path / "run", keep_open=True, report=False)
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


def test_stored_calibration_round_trip_and_refusals(tmp_path):
    import json

    import numpy as np
    import pytest

    from frontend.calibration import TiltCalibration
    from service.calibration_store import CalibrationFileError, load_tilt_calibration, save_tilt_calibration

    axis = np.array([0.0, -math.cos(math.radians(3.0)), math.sin(math.radians(3.0))])
    cal = TiltCalibration(True, "", math.radians(3.0), math.radians(1.0), axis, 18, 3, 2e-4, math.radians(0.3))
    path = save_tilt_calibration(tmp_path / "cal.json", cal, source="test")
    back = load_tilt_calibration(path)
    assert back.valid and math.isclose(back.pitch_rad, cal.pitch_rad, abs_tol=1e-12)
    assert math.isclose(back.roll_rad, cal.roll_rad, abs_tol=1e-12)
    assert np.allclose(back.axis_c, axis) and back.num_rotations == 18
    assert math.isclose(back.floor_tilt_rad, cal.floor_tilt_rad, abs_tol=1e-12) and not back.planar_motion
    # no straight move measured (null), or a file from before the field: the camera stays planar
    for change in ({"floor_tilt_deg": None}, "drop"):
        doc = json.loads(path.read_text())
        if change == "drop":
            del doc["floor_tilt_deg"]
        else:
            doc.update(change)
        (tmp_path / "old.json").write_text(json.dumps(doc))
        old = load_tilt_calibration(tmp_path / "old.json")
        assert math.isnan(old.floor_tilt_rad) and old.planar_motion

    with pytest.raises(CalibrationFileError, match="invalid"):
        save_tilt_calibration(tmp_path / "bad.json", TiltCalibration(False, "too few turns", 0.0, 0.0, axis, 0, 0, 0.0))
    with pytest.raises(CalibrationFileError, match="no such calibration file"):
        load_tilt_calibration(tmp_path / "missing.json")
    doc = json.loads(path.read_text())
    for change, message in (({"schema": "other"}, "schema"), ({"pitch_deg": float("nan")}, "pitch_deg"),
                            ({"roll_deg": 45.0}, "roll_deg"), ({"axis_c": [0, 0, 2]}, "unit vector"),
                            ({"axis_c": [0, 1]}, "axis_c"), ({"floor_tilt_deg": -0.1}, "floor_tilt_deg"),
                            ({"floor_tilt_deg": "flat"}, "floor_tilt_deg")):
        p = tmp_path / "edited.json"
        p.write_text(json.dumps({**doc, **change}))
        with pytest.raises(CalibrationFileError, match=message):
            load_tilt_calibration(p)
    (tmp_path / "garbage.json").write_text("{not json")
    with pytest.raises(CalibrationFileError, match="not a readable JSON"):
        load_tilt_calibration(tmp_path / "garbage.json")


def test_stored_calibration_levels_the_mission_and_is_published(tmp_path):
    """A stored calibration levels the mission's camera and goes to `camera/levelled` (in the run's log)."""
    import numpy as np

    from frontend.calibration import TiltCalibration
    from service.calibration_store import save_tilt_calibration
    from service.mcap_log import read_log

    pitch, roll = math.radians(2.5), math.radians(-0.7)
    axis = np.array([0.0, -1.0, 0.0])  # not used by the mission: it applies pitch and roll
    path = save_tilt_calibration(tmp_path / "cal.json", TiltCalibration(True, "", pitch, roll, axis, 9, 3, 1e-4))
    cfg = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{
        "sim.world": "small", "sim.camera": "realistic", "planner.camera_calibration": str(path)})
    out = run_all(cfg, mission="scripted", run_dir=tmp_path / "run", keep_open=True, report=False)
    try:
        planner = out.nodes.planner
        assert planner.tilt_calibration is not None and planner.tilt_calibration.valid
        assert math.isclose(planner.ctx.camera.pitch_rad, pitch) and math.isclose(planner.ctx.camera.roll_rad, roll)
    finally:
        out.nodes.close()
    levelled = [msg for _, msg in read_log(out.log_path).messages("camera/levelled")]
    assert len(levelled) == 1
    assert math.isclose(levelled[0].pitch_rad, pitch) and math.isclose(levelled[0].roll_rad, roll)


@pytest.mark.slow
def test_calibrate_camera_command_stores_a_usable_file(tmp_path, capsys):
    from service.calibration_store import load_tilt_calibration
    from service.cli import main
    from service.sim.world import load_world, shipped_world_path

    out = tmp_path / "cam.json"
    assert main(["calibrate-camera", "--world", "small", "--camera", "realistic", "--out", str(out)]) == 0
    assert f"stored in {out}" in capsys.readouterr().out
    cal = load_tilt_calibration(out)
    true = load_world(shipped_world_path("small")).cameras["realistic"].camera
    assert abs(math.degrees(cal.pitch_rad - true.pitch_rad)) < TILT_CALIB_TOL_DEG
    assert abs(math.degrees(cal.roll_rad - true.roll_rad)) < TILT_CALIB_TOL_DEG


def test_run_refuses_a_bad_calibration_file_before_starting(tmp_path, capsys):
    from service.cli import main

    bad = tmp_path / "cal.json"
    bad.write_text('{"schema": "visnav.TiltCalibration.v1", "pitch_deg": "three"}')
    assert main(["run", "--world", "small", "--mission", "scripted", "--camera-calibration", str(bad),
                 "--log-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "pitch_deg: expected a finite number" in err and str(bad) in err
    assert not any(tmp_path.glob("*/run.mcap")), "no run was started"
