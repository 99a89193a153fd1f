"""`factors.measurements` instances <-> the JSON object inside a `MeasurementMsg` (tagged by `type`)."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

import numpy as np

from factors import measurements as fm
from factors.measurements import Measurement, MeasurementError, NodeKey
from service.messages.validate import MessageError, check_finite, checked_covariance, raise_type

MEASUREMENT_TYPES: dict[str, type] = {
    "odometry": fm.OdometryStep,
    "relpose": fm.RelativePose,
    "range": fm.Range,
    "coincidence": fm.PoseCoincidence,
    "prior": fm.PosePrior,
}
_MEASUREMENT_KIND = {cls: kind for kind, cls in MEASUREMENT_TYPES.items()}


def measurement_kind(m: Measurement) -> str:
    """The topic suffix / wire tag of a `factors.measurements` instance ('relpose', 'range', ...)."""
    try:
        return _MEASUREMENT_KIND[type(m)]
    except KeyError:
        raise MessageError("bad_field", f"not a measurement: {type(m).__name__}") from None


def measurement_to_dict(m: Measurement) -> dict[str, Any]:
    out: dict[str, Any] = {"type": measurement_kind(m)}
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
        if isinstance(v, NodeKey):
            v = str(v)
        elif isinstance(v, tuple):
            v = [list(row) for row in v]
        elif isinstance(v, (np.floating, np.integer)):
            v = v.item()
        out[f.name] = v
    return out


def _reason_of(msg: str) -> str:
    if "sigma" in msg:
        return "bad_sigma"
    if "covariance" in msg or "definite" in msg:
        return "bad_covariance"
    return "non_finite" if "finite" in msg else "bad_field"


def measurement_from_dict(d: Any) -> Measurement:
    if not isinstance(d, dict):
        raise MessageError("bad_field", f"measurement must be an object, got {type(d).__name__}")
    kind = d.get("type")
    cls = MEASUREMENT_TYPES.get(kind)  # type: ignore[arg-type]
    if cls is None:
        raise MessageError("bad_field", f"unknown measurement type {kind!r}; known {sorted(MEASUREMENT_TYPES)}")
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            if f.default is not dataclasses.MISSING:
                continue
            raise MessageError("bad_field", f"{kind} measurement lacks {f.name!r}")
        v = d[f.name]
        t = hints[f.name]
        try:
            if t is NodeKey:
                v = NodeKey.parse(v) if isinstance(v, str) else raise_type(f.name, v, "key string")
            elif t is bool:
                if not isinstance(v, bool):
                    raise_type(f.name, v, "boolean")
            elif t is float:
                check_finite(f"{kind}.{f.name}", v)
                v = float(v)
            elif f.name == "covariance":
                v = checked_covariance(f"{kind}.covariance", v, 3)
        except MeasurementError as e:
            raise MessageError("bad_field", str(e)) from None
        kwargs[f.name] = v
    try:
        return cls(**kwargs)
    except MeasurementError as e:
        raise MessageError(_reason_of(str(e)), str(e)) from None
