"""Field checks shared by the message types and the decoder; every refusal is a `MessageError`."""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from factors import measurements as fm
from factors.measurements import MeasurementError
from visnav.errors import VisnavError

Cov3 = tuple[tuple[float, ...], ...]

_ID_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


class MessageError(VisnavError, ValueError):
    """A payload was refused; `reason` is a short machine-readable category for counters."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def check_finite(name: str, v: float) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise MessageError("non_finite", f"{name} must be a finite number, got {v!r}")


def check_positive(name: str, v: float) -> None:
    check_finite(name, v)
    if v <= 0.0:
        raise MessageError("bad_sigma", f"{name} must be > 0, got {v!r}")


def checked_covariance(name: str, cov: Any, dim: int) -> Cov3:
    """`cov` as a tuple of row tuples once `factors.measurements` accepts it (symmetric, positive definite)."""
    try:
        c = fm.check_covariance(name, np.asarray(cov, dtype=float), dim)
    except (MeasurementError, ValueError, TypeError) as e:
        raise MessageError("bad_covariance", str(e)) from None
    return tuple(tuple(float(v) for v in row) for row in c)


def check_nonneg_int(name: str, v: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise MessageError("bad_field", f"{name} must be a non-negative integer, got {v!r}")


def check_ident(name: str, v: str) -> None:
    if not isinstance(v, str) or not _ID_RE.match(v):
        raise MessageError("bad_field", f"{name} must match {_ID_RE.pattern}, got {v!r}")


def check_bool(name: str, v: Any, detail: str = "") -> None:
    if not isinstance(v, bool):
        raise MessageError("bad_field", f"{name} must be a {detail or 'boolean'}")


def raise_type(name: str, v: Any, expected: str) -> Any:
    raise MessageError("bad_field", f"{name} must be a {expected}, got {type(v).__name__}")


def check_numbers(name: str, obj: Any, depth: int = 0) -> None:
    """Refuse NaN/inf anywhere in a nested JSON value (json.loads accepts 'NaN')."""
    if depth > 20:
        raise MessageError("bad_field", f"{name} is nested too deeply")
    if isinstance(obj, float) and not math.isfinite(obj):
        raise MessageError("non_finite", f"{name} contains a non-finite number")
    if isinstance(obj, dict):
        for k, v in obj.items():
            check_numbers(f"{name}.{k}", v, depth + 1)
    elif isinstance(obj, list):
        for v in obj:
            check_numbers(name, v, depth + 1)
