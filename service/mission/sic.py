"""Single image cover (seed slides 20-22): where else an image would still match this one.

The SIC of an image taken at pose P is the set of configurations (x, y,
theta) from which a second image would match it. The thesis estimated it
experimentally and claimed its size grows linearly with the distance from the
viewed scene (slide 21), with three scores: No, Maybe, Yes. We do the same in
the simulator (`calibrate`): around reference images at several distances
from a wall, views are taken on a grid of offsets (dx, dy, dtheta) in the
reference's body frame (x forward towards the scene, y left), the real target
matcher scores them, and the results are pooled in distance-normalised
coordinates (dx / D, dy / D, dtheta) after checking that the Yes extent
scales linearly with D. The table is shipped as `service/data/sic.json`
(with the command that made it) and loaded by the planner (`load_sic`).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

NO, MAYBE, YES = 0, 1, 2
LEVEL_NAMES = {NO: "No", MAYBE: "Maybe", YES: "Yes"}

DATA_PATH = Path(__file__).resolve().parent.parent / "data" / "sic.json"


class SicError(ValueError):
    """The SIC data file is missing or malformed."""


@dataclass(frozen=True)
class SingleImageCover:
    """A distance-normalised SIC table.

    Attributes:
        u_axis: (Nu,) bin centres of dx / D (forward offset of the second view over the scene distance).
        v_axis: (Nv,) bin centres of dy / D (leftward offset over the scene distance).
        dtheta_axis_rad: (Nt,) bin centres of heading(second) - heading(reference).
        levels: (Nu, Nv, Nt) int8, NO / MAYBE / YES.
        min_dist_m, max_dist_m: range of scene distances the table was measured over.
        scaling: linear fit of the Yes extent against distance (slide 21), for the record.
        provenance: how the table was made (command, date, worlds).
    """

    u_axis: np.ndarray
    v_axis: np.ndarray
    dtheta_axis_rad: np.ndarray
    levels: np.ndarray
    min_dist_m: float = 0.5
    max_dist_m: float = 6.0
    scaling: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        shape = (len(self.u_axis), len(self.v_axis), len(self.dtheta_axis_rad))
        if self.levels.shape != shape:
            raise SicError(f"levels shape {self.levels.shape} does not match axes {shape}")

    @property
    def du(self) -> float:
        return float(self.u_axis[1] - self.u_axis[0])

    @property
    def dv(self) -> float:
        return float(self.v_axis[1] - self.v_axis[0])

    @property
    def dt(self) -> float:
        return float(self.dtheta_axis_rad[1] - self.dtheta_axis_rad[0])

    def level(self, dx_m, dy_m, dtheta_rad, dist_m) -> np.ndarray:
        """Level (NO/MAYBE/YES) of a second view at offset (dx, dy, dtheta) in the reference body frame.

        `dist_m` is the reference image's distance to the viewed scene; the
        offsets are normalised by it (linear scaling, slide 21). Arrays
        broadcast; outside the table is NO.
        """
        d = np.clip(np.asarray(dist_m, float), self.min_dist_m, self.max_dist_m)
        u = np.asarray(dx_m, float) / d
        v = np.asarray(dy_m, float) / d
        t = (np.asarray(dtheta_rad, float) + math.pi) % (2 * math.pi) - math.pi
        iu = np.rint((u - self.u_axis[0]) / self.du).astype(int)
        iv = np.rint((v - self.v_axis[0]) / self.dv).astype(int)
        it = np.rint((t - self.dtheta_axis_rad[0]) / self.dt).astype(int)
        nu, nv, nt = self.levels.shape
        ok = (iu >= 0) & (iu < nu) & (iv >= 0) & (iv < nv) & (it >= 0) & (it < nt)
        out = np.zeros(np.broadcast(iu, iv, it).shape, np.int8)
        iu, iv, it, ok = np.broadcast_arrays(iu, iv, it, ok)
        out[ok] = self.levels[iu[ok], iv[ok], it[ok]]
        return out

    def extent(self, level: int = YES) -> tuple[float, float, float]:
        """Half-extents (|u|max, |v|max, |dtheta|max) of the region with at least `level`."""
        m = self.levels >= level
        if not m.any():
            return (0.0, 0.0, 0.0)
        iu, iv, it = np.nonzero(m)
        return (float(np.max(np.abs(self.u_axis[iu]))), float(np.max(np.abs(self.v_axis[iv]))),
                float(np.max(np.abs(self.dtheta_axis_rad[it]))))

    def volume(self, dist_m: float, level: int = YES) -> float:
        """Configuration-space volume (m^2 rad) of the region with at least `level` at scene distance D."""
        return float(np.count_nonzero(self.levels >= level)) * self.du * self.dv * dist_m * dist_m * self.dt

    # ------------------------------------------------------------------ I/O
    def to_json(self) -> dict:
        return {
            "format": "visnav-sic-1",
            "u_axis": [round(float(x), 6) for x in self.u_axis],
            "v_axis": [round(float(x), 6) for x in self.v_axis],
            "dtheta_axis_deg": [round(math.degrees(float(x)), 4) for x in self.dtheta_axis_rad],
            "levels": self.levels.astype(int).tolist(),
            "min_dist_m": self.min_dist_m,
            "max_dist_m": self.max_dist_m,
            "scaling": self.scaling,
            "provenance": self.provenance,
        }

    @classmethod
    def from_json(cls, doc: dict) -> "SingleImageCover":
        if doc.get("format") != "visnav-sic-1":
            raise SicError(f"unknown SIC format {doc.get('format')!r}, expected 'visnav-sic-1'")
        try:
            return cls(u_axis=np.asarray(doc["u_axis"], float), v_axis=np.asarray(doc["v_axis"], float),
                       dtheta_axis_rad=np.radians(np.asarray(doc["dtheta_axis_deg"], float)),
                       levels=np.asarray(doc["levels"], np.int8), min_dist_m=float(doc["min_dist_m"]),
                       max_dist_m=float(doc["max_dist_m"]), scaling=dict(doc.get("scaling", {})),
                       provenance=dict(doc.get("provenance", {})))
        except KeyError as e:
            raise SicError(f"SIC file lacks key {e}") from None


def analytic_sic(yes_axes=(0.12, 0.08, math.radians(10.0)), maybe_axes=(0.25, 0.16, math.radians(22.0)),
                 provenance: dict | None = None) -> SingleImageCover:
    """An ellipsoidal SIC (normalised semi-axes for Yes and Maybe): a stand-in and a test fixture."""
    u = np.round(np.arange(-0.40, 0.4001, 0.02), 6)
    v = np.round(np.arange(-0.30, 0.3001, 0.02), 6)
    t = np.radians(np.arange(-40.0, 40.001, 5.0))
    U, V, T = np.meshgrid(u, v, t, indexing="ij")

    def inside(ax):
        return (U / ax[0]) ** 2 + (V / ax[1]) ** 2 + (T / ax[2]) ** 2 <= 1.0

    levels = np.where(inside(yes_axes), YES, np.where(inside(maybe_axes), MAYBE, NO)).astype(np.int8)
    return SingleImageCover(u, v, t, levels, provenance=provenance or {"kind": "analytic"})


def load_sic(path: str | Path | None = None) -> SingleImageCover:
    """Load the shipped (or a given) SIC table; raises `SicError` with the path when it is unusable."""
    p = Path(path) if path is not None else DATA_PATH
    if not p.exists():
        raise SicError(f"SIC data file {p} does not exist; regenerate it with `visnav calibrate-sic`")
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise SicError(f"SIC data file {p} is not JSON: {e}") from None
    return SingleImageCover.from_json(doc)


def load_sic_or_default(path: str | Path | None = None) -> SingleImageCover:
    try:
        return load_sic(path)
    except SicError as e:
        log.warning("%s; using the analytic stand-in SIC", e)
        return analytic_sic()
