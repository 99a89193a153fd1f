"""NodeKey <-> GTSAM key: robot poses X(k), the reference R (seed slide 30), targets T(i).

`NodeKey` is the wire/contract form (factors/measurements.py); GTSAM wants an
integer `Key`. We use `gtsam.symbol(char, index)` with the same letters as the
wire form ('x', 'r', 't'), so a key printed by GTSAM reads like the wire key.
"""

from __future__ import annotations

import gtsam

from factors.measurements import MeasurementError, NodeKey, NodeKind

_CHAR_TO_KIND = {kind.value: kind for kind in NodeKind}


def to_gtsam(key: NodeKey) -> int:
    """The GTSAM integer key of `key` (e.g. 'x12' -> gtsam.symbol('x', 12))."""
    if not isinstance(key, NodeKey):
        raise MeasurementError(f"expected a NodeKey, got {key!r}")
    return int(gtsam.symbol(key.kind.value, int(key.index)))


def from_gtsam(key: int) -> NodeKey:
    """Inverse of `to_gtsam`; raises MeasurementError for a key that is not one of ours."""
    sym = gtsam.Symbol(int(key))
    char = chr(sym.chr())
    kind = _CHAR_TO_KIND.get(char)
    if kind is None:
        raise MeasurementError(f"GTSAM key {key} ({char}{sym.index()}) is not a visnav node key")
    return NodeKey(kind, int(sym.index()))
