"""Camera mount-tilt calibration on disk (`visnav calibrate-camera --out FILE` stores the tilt).

`visnav calibrate-camera --out FILE` writes the `frontend.calibration.TiltCalibration`
as JSON; `visnav run --camera-calibration FILE` (config `planner.camera_calibration`)
levels the camera with it before the mission instead of calibrating again. The file
is validated on load (schema name, finite numbers, a tilt a mount can have) and a
bad file is refused with what is wrong, before any robot moves.

    {"schema": "visnav.TiltCalibration.v1", "pitch_deg": 3.01, "roll_deg": 0.99,
     "axis_c": [...], "residual_rad": 1e-4, "num_rotations": 18, "num_translations": 3,
     "floor_tilt_deg": 0.24, "camera_id": "cam0", "source": "simulator room/realistic seed 0",
     "created_utc": "..."}

`floor_tilt_deg` (`TiltCalibration.floor_tilt_rad`; null when no straight move was measured, and
absent from files written without it) decides whether the planar model holds; a missing or null
value leaves the camera planar.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from frontend.calibration import TiltCalibration
from visnav.errors import VisnavError

SCHEMA = "visnav.TiltCalibration.v1"
MAX_TILT_DEG = 30.0
"""A larger pitch or roll is not a mount error the planar model can be levelled from: refuse the file."""


class CalibrationFileError(VisnavError, ValueError):
    """A calibration file that cannot be used (missing, not JSON, wrong schema, bad numbers)."""


def save_tilt_calibration(path: str | Path, cal: TiltCalibration, *, camera_id: str = "", source: str = "") -> Path:
    """Write a valid calibration as JSON; returns the path. Refuses an invalid calibration."""
    if not cal.valid:
        raise CalibrationFileError(f"refusing to store an invalid tilt calibration ({cal.reason})")
    doc = {"schema": SCHEMA, "pitch_deg": math.degrees(cal.pitch_rad), "roll_deg": math.degrees(cal.roll_rad),
           "axis_c": [float(v) for v in np.asarray(cal.axis_c, dtype=float)], "residual_rad": float(cal.residual_rad),
           "num_rotations": int(cal.num_rotations), "num_translations": int(cal.num_translations),
           "floor_tilt_deg": math.degrees(cal.floor_tilt_rad) if math.isfinite(cal.floor_tilt_rad) else None,
           "camera_id": camera_id, "source": source,
           "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc, indent=2) + "\n")
    return p


def _number(doc: dict[str, Any], key: str, path: Path) -> float:
    v = doc.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CalibrationFileError(f"{path}: {key}: expected a finite number, got {v!r}")
    return float(v)


def _count(doc: dict[str, Any], key: str, path: Path) -> int:
    v = doc.get(key, 0)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise CalibrationFileError(f"{path}: {key}: expected a non-negative integer, got {v!r}")
    return v


def load_tilt_calibration(path: str | Path) -> TiltCalibration:
    """Read and validate a file written by `save_tilt_calibration`."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise CalibrationFileError(
            f"{p}: no such calibration file (make one with `visnav calibrate-camera --out {p}`)") from None
    except (OSError, json.JSONDecodeError) as e:
        raise CalibrationFileError(f"{p}: not a readable JSON calibration file ({e})") from e
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise CalibrationFileError(f"{p}: schema: expected {SCHEMA!r}, got {got!r}")
    pitch, roll = _number(doc, "pitch_deg", p), _number(doc, "roll_deg", p)
    for key, v in (("pitch_deg", pitch), ("roll_deg", roll)):
        if abs(v) > MAX_TILT_DEG:
            raise CalibrationFileError(f"{p}: {key}: {v:.2f} deg is beyond the {MAX_TILT_DEG:.0f} deg a mount tilt "
                                       "can be levelled from")
    axis = doc.get("axis_c")
    if (not isinstance(axis, list) or len(axis) != 3
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in axis)):
        raise CalibrationFileError(f"{p}: axis_c: expected 3 finite numbers, got {axis!r}")
    a = np.asarray(axis, dtype=float)
    if not 0.99 < float(np.linalg.norm(a)) < 1.01:
        raise CalibrationFileError(f"{p}: axis_c: expected a unit vector, got norm {float(np.linalg.norm(a)):.3f}")
    residual = _number(doc, "residual_rad", p)
    floor = math.nan
    if doc.get("floor_tilt_deg") is not None:
        floor = _number(doc, "floor_tilt_deg", p)
        if not 0.0 <= floor <= MAX_TILT_DEG:
            raise CalibrationFileError(f"{p}: floor_tilt_deg: expected an angle in [0, {MAX_TILT_DEG:.0f}] deg, "
                                       f"got {floor!r}")
        floor = math.radians(floor)
    return TiltCalibration(True, "", math.radians(pitch), math.radians(roll), a,
                           _count(doc, "num_rotations", p), _count(doc, "num_translations", p), residual, floor)
