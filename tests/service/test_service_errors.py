"""The service's refusals are VisnavErrors (one `except VisnavError` at a process boundary catches them)
and stay ValueErrors for existing callers."""

from __future__ import annotations

import json

import pytest

from service.calibration_store import CalibrationFileError, load_tilt_calibration
from service.config import ConfigError
from service.messages import MessageError, decode
from visnav.errors import VisnavError


@pytest.mark.parametrize("cls", [MessageError, ConfigError, CalibrationFileError])
def test_errors_derive_from_visnav_error_and_value_error(cls):
    assert issubclass(cls, VisnavError) and issubclass(cls, ValueError)


def test_a_message_refusal_is_caught_as_visnav_error():
    with pytest.raises(VisnavError) as e:
        decode(b"not json")
    assert isinstance(e.value, MessageError) and e.value.reason == "not_json"


def test_calibration_counts_must_be_integers(tmp_path):
    doc = {"schema": "visnav.TiltCalibration.v1", "pitch_deg": 3.0, "roll_deg": 1.0, "axis_c": [0.0, 1.0, 0.0],
           "residual_rad": 1e-4, "num_rotations": "eighteen", "num_translations": 3}
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(CalibrationFileError) as e:
        load_tilt_calibration(p)
    assert str(e.value) == f"{p}: num_rotations: expected a non-negative integer, got 'eighteen'"
    doc["num_rotations"] = 18
    p.write_text(json.dumps(doc))
    cal = load_tilt_calibration(p)
    assert (cal.num_rotations, cal.num_translations) == (18, 3)
