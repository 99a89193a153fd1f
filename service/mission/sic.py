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
(with the command that made it and its raw views) and loaded by the planner
(`load_sic`).

Measured shape (2560 views, room + small): a cone from the scene. Views
within about 30 degrees of the reference's viewing direction, seen from the
scene centre, match with |dtheta| up to about 30 degrees, from close to the
scene back to the far wall (Yes rate 0.95 within 10 degrees at 1-3 D behind,
0.5 at 20-30 degrees); sideways of the cone they do not (0.03 at 50-70
degrees). The first table sampled only |dx / D| <= 1, |dy / D| <= 0.8 and was
cut there (`SAMPLE_BOX`); the fit smooths in viewing angle, log distance and
dtheta (`_view_coords`), in which the cone is a box.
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


# ====================================================================== calibration
@dataclass(frozen=True)
class SicSample:
    """One calibration view: offset in the reference body frame, scene distance, matcher score and level."""

    dx_m: float
    dy_m: float
    dtheta_rad: float
    dist_m: float
    score: float
    level: int


def _truth_room(world, resolution_m: float = 0.05):
    from service.mission.roommap import grid_from_segments

    segs = np.asarray(world.wall_segments(), float).reshape(-1, 4)
    obst = [np.asarray(p, float) for p in world.obstacle_footprints()]
    xmin, ymin, xmax, ymax = world.bounds
    sx, sy, _ = world.start_pose
    return grid_from_segments(np.concatenate([segs, np.asarray(world.obstacle_segments(), float).reshape(-1, 4)]),
                              obst, (xmin - 0.2, ymin - 0.2, xmax + 0.2, ymax + 0.2), resolution_m, 0.0, (sx, sy))


def reference_poses(world, distances_m, per_distance: int, rng: np.random.Generator, min_features: int = 400):
    """Reference poses facing a textured scene at about each distance (truth; calibration only)."""
    from frontend.features import extract
    from service.sim.robot import SimRobot

    room = _truth_room(world)
    sim = SimRobot(world, "ideal", seed=int(rng.integers(1 << 30)))
    out = []
    for D in distances_m:
        got, tries = 0, 0
        while got < per_distance and tries < 4000:
            tries += 1
            x, y = rng.uniform(world.bounds[:2], world.bounds[2:])
            th = rng.uniform(-math.pi, math.pi)
            if not world.is_free(x, y, 0.3):
                continue
            d = room.ray_distance(x, y, th)
            # the whole field of view should see the scene at about D (a frontal-ish wall)
            ds = [room.ray_distance(x, y, th + a) * math.cos(a) for a in (-0.4, 0.0, 0.4)]
            if abs(d - D) > 0.1 * D or max(ds) - min(ds) > 0.25 * D:
                continue
            sim.teleport((x, y, th))
            if len(extract(sim.capture())) < min_features:
                continue
            out.append(((float(x), float(y), float(th)), float(d)))
            got += 1
    return out


SAMPLE_BOX = (3.0, 1.0, 2.0, 60.0)
"""extent of the sampled offsets: dx / D from -3.0 (backwards, away from the scene) to +1.0 (at the scene),
|dy| / D <= 2.0, |dtheta| <= 60 deg. The first table (session 1) sampled |dx / D| <= 1, |dy / D| <= 0.8 and
its Yes region touched that box on every side at dtheta = 0 (views from behind contain the reference's
scene): it was cut by the experiment, not by the matcher. Targets were then recognised from offsets of
(-1.7, -1.4) D (two_rooms, first stop), far outside the old box."""
TABLE_U = (-3.0, 1.0, 0.05)
TABLE_V = (-2.0, 2.0, 0.05)
TABLE_T_DEG = (-60.0, 60.0, 5.0)


def _axis(lo, hi, step):
    return np.round(np.arange(lo, hi + 1e-9, step), 6)


def sample_views(world, ref_pose, dist_m: float, n: int, rng: np.random.Generator, box=SAMPLE_BOX,
                 camera_profile: str = "ideal", seed: int = 0) -> list[SicSample]:
    """Views at random offsets around one reference pose, scored by the real target matcher.

    `box` is (u_back, u_fwd, |v|, |dtheta| deg) as `SAMPLE_BOX`, or a symmetric (|u|, |v|, |dtheta| deg).
    """
    from frontend.features import extract
    from frontend.target_match import TargetMatcher
    from service.sim.robot import SimRobot

    sim = SimRobot(world, camera_profile, seed=seed)
    sim.teleport(ref_pose)
    ref = extract(sim.capture())
    matcher = TargetMatcher({0: ref}, sim.camera)
    x0, y0, t0 = ref_pose
    c, s = math.cos(t0), math.sin(t0)
    out = []
    if len(box) == 3:  # symmetric (|u|, |v|, |t deg|)
        box = (box[0], box[0], box[1], box[2])
    back, fwd, vmax, tmax = box
    while len(out) < n:
        # denser near the reference (the heading boundary lies close to it); u backwards and forwards alike
        u, v, t = rng.uniform(-1, 1, 3) ** 2 * np.sign(rng.uniform(-1, 1, 3))
        u = u * (back if u < 0 else fwd)
        dx, dy, dth = u * dist_m, v * vmax * dist_m, math.radians(t * tmax)
        x, y = x0 + c * dx - s * dy, y0 + s * dx + c * dy
        if not world.is_free(x, y, 0.2):
            continue
        sim.teleport((x, y, t0 + dth))
        m = matcher.score_one(extract(sim.capture()), 0)
        out.append(SicSample(dx, dy, dth, dist_m, float(m.score), int(m.level.value)))
    return out


def _view_coords(u: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(angle off the reference's axis seen from the scene centre, log distance to the scene over D, dtheta).

    The coordinates the smoothing works in: the measured Yes region is a cone from the scene (views within
    about 30 degrees of the reference's viewing direction match, from the scene up to the back of the room),
    which these make a box of even width, so one kernel fits near and far views alike.
    """
    back = np.maximum(1.0 - u, 0.05)
    return np.stack([np.arctan2(v, back), np.log(back), t], -1)


def fit_table(samples: list[SicSample], yes_p: float = 0.7, maybe_p: float = 0.5,
              kernel=(math.radians(4.0), 0.12, math.radians(5.0)), min_evidence: float = 2.0,
              axes=None) -> np.ndarray:
    """Kernel-smoothed P(Yes), P(>= Maybe) on the distance-normalised table grid -> levels.

    The kernel is Gaussian in `_view_coords` (viewing angle, log scene distance, dtheta); cells with less
    than `min_evidence` kernel weight (about two views nearby) are No: no evidence, no cover. `axes` =
    ((lo, hi, step) of u, of v, of dtheta deg) overrides the table's `TABLE_U`, `TABLE_V`, `TABLE_T_DEG`.
    """
    au, av, at = axes if axes is not None else (TABLE_U, TABLE_V, TABLE_T_DEG)
    u_axis, v_axis = _axis(*au), _axis(*av)
    t_axis = np.radians(_axis(*at))
    su = np.array([s.dx_m / s.dist_m for s in samples])
    sv = np.array([s.dy_m / s.dist_m for s in samples])
    st = np.array([s.dtheta_rad for s in samples])
    lv = np.array([s.level for s in samples])
    U, V, T = np.meshgrid(u_axis, v_axis, t_axis, indexing="ij")
    g = _view_coords(U.ravel(), V.ravel(), T.ravel())
    x = _view_coords(su, sv, st)
    py = np.zeros(g.shape[0])
    pm = np.zeros(g.shape[0])
    wsum = np.zeros(g.shape[0])
    k = np.asarray(kernel)
    c = 48  # samples per chunk: (cells x chunk x 3) float64 stays near 200 MB on the wide table
    for a in range(0, len(samples), c):
        d = (g[:, None, :] - x[None, a:a + c]) / k
        w = np.exp(-0.5 * np.sum(d * d, axis=2))
        wsum += w.sum(1)
        py += (w * (lv[a:a + c] >= YES)).sum(1)
        pm += (w * (lv[a:a + c] >= MAYBE)).sum(1)
    enough = wsum >= min_evidence
    with np.errstate(invalid="ignore", divide="ignore"):
        py, pm = py / wsum, pm / wsum
    levels = np.where(enough & (py >= yes_p), YES, np.where(enough & (pm >= maybe_p), MAYBE, NO)).astype(np.int8)
    return u_axis, v_axis, t_axis, levels.reshape(U.shape)


def samples_from_json(doc: dict) -> list[SicSample]:
    """The raw calibration views stored with a table by `visnav calibrate-sic` (empty if none)."""
    rows = doc.get("samples", {}).get("rows", [])
    return [SicSample(r[0], r[1], math.radians(r[2]), r[3], math.nan, int(r[4])) for r in rows]


def yes_extent_m(samples: list[SicSample], dist_m: float) -> float:
    """Scale of the Yes region at one distance: RMS lateral+forward offset of the Yes views (metres)."""
    ys = [s for s in samples if s.dist_m == dist_m and s.level >= YES]
    if len(ys) < 3:
        return 0.0
    return float(np.sqrt(np.mean([s.dx_m ** 2 + s.dy_m ** 2 for s in ys])))


def calibrate(worlds=("room", "small"), distances_m=(1.0, 1.5, 2.0, 3.0), refs_per_distance: int = 2,
              views_per_ref: int = 150, seed: int = 0, command: str = "") -> SingleImageCover:
    """The experiment of slides 20-22 in the simulator; returns the fitted distance-normalised SIC."""
    from service.sim.world import load_world, shipped_world_path

    rng = np.random.default_rng(seed)
    samples: list[SicSample] = []
    t0 = time.perf_counter()
    used = []
    for wname in worlds:
        world = load_world(shipped_world_path(wname))
        refs = reference_poses(world, distances_m, refs_per_distance, rng)
        for pose, d in refs:
            s = sample_views(world, pose, d, views_per_ref, rng, seed=int(rng.integers(1 << 30)))
            # bin the reference's distance to the nominal one for the scaling fit
            nominal = min(distances_m, key=lambda D: abs(D - d))
            samples += [SicSample(x.dx_m, x.dy_m, x.dtheta_rad, x.dist_m, x.score, x.level) for x in s]
            used.append({"world": wname, "pose": [round(v, 3) for v in pose], "dist_m": round(d, 3),
                         "nominal_m": nominal, "yes": sum(x.level == YES for x in s),
                         "maybe": sum(x.level == MAYBE for x in s), "views": len(s)})
            log.info("SIC reference %s %s at %.2f m: %d Yes, %d Maybe of %d views (%.0f s)", wname,
                     np.round(pose, 2), d, used[-1]["yes"], used[-1]["maybe"], len(s), time.perf_counter() - t0)
    # slide 21: the cover's size is linear in the distance. Check it: Yes extent per nominal distance, over
    # the views of the core box |dx| <= D, |dy| <= 0.8 D that fits in the rooms at every distance (further
    # back the room's own walls cut the offsets at 3 m, not the matcher)
    ext = []
    for D in distances_m:
        group = [s for s, u in zip(_group(samples, used), used) if u["nominal_m"] == D]
        flat = [x for g in group for x in g if abs(x.dx_m) <= x.dist_m and abs(x.dy_m) <= 0.8 * x.dist_m]
        if flat:
            ys = [x for x in flat if x.level >= YES]
            if len(ys) >= 3:
                ext.append((D, float(np.sqrt(np.mean([x.dx_m ** 2 + x.dy_m ** 2 for x in ys])))))
    scaling = {}
    if len(ext) >= 2:
        Ds, Es = np.array(ext).T
        A = np.stack([Ds, np.ones_like(Ds)], 1)
        (a, b), *_ = np.linalg.lstsq(A, Es, rcond=None)
        pred = A @ [a, b]
        r2 = 1.0 - float(np.sum((Es - pred) ** 2) / max(np.sum((Es - Es.mean()) ** 2), 1e-12))
        scaling = {"yes_rms_offset_m": [[float(d), round(float(e), 4)] for d, e in ext],
                   "slope": round(float(a), 4), "intercept_m": round(float(b), 4), "r2": round(r2, 3)}
    u, v, t, levels = fit_table(samples)
    prov = {"command": command or "visnav calibrate-sic", "seed": seed, "worlds": list(worlds),
            "distances_m": list(distances_m), "views": len(samples), "references": used,
            "matcher": "frontend.target_match.TargetMatcher (default thresholds)",
            "thresholds": _thresholds(),
            "wall_s": round(time.perf_counter() - t0, 1),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    return SingleImageCover(u, v, t, levels, min_dist_m=min(distances_m) * 0.5, max_dist_m=max(distances_m) * 2.0,
                            scaling=scaling, provenance=prov), samples


def _thresholds() -> dict:
    from dataclasses import asdict

    from frontend.target_match import TargetThresholds

    return {k: v for k, v in asdict(TargetThresholds()).items() if isinstance(v, (int, float))}


def _group(samples, used):
    out, k = [], 0
    for u in used:
        out.append(samples[k:k + u["views"]])
        k += u["views"]
    return out


def calibrate_sic_main(args: argparse.Namespace) -> int:
    """`visnav calibrate-sic [--world W[,W2]] [--seed S] [--out PATH] [--quick]`: regenerate the SIC table."""
    worlds = tuple((getattr(args, "world", None) or "room,small").split(","))
    seed = int(getattr(args, "seed", None) or 0)
    quick = bool(getattr(args, "quick", False))
    out = Path(getattr(args, "out", None) or DATA_PATH)
    cmd = "visnav calibrate-sic" + (f" --world {','.join(worlds)}" if getattr(args, "world", None) else "") + \
        (f" --seed {seed}" if getattr(args, "seed", None) else "") + (" --quick" if quick else "")
    sic, samples = calibrate(worlds, refs_per_distance=1 if quick else 2, views_per_ref=40 if quick else 160,
                             seed=seed, command=cmd)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = sic.to_json()
    # the raw views ride along (not read by the planner): the table can be refitted or checked without rerunning
    doc["samples"] = {"columns": ["dx_m", "dy_m", "dtheta_deg", "dist_m", "level"],
                      "rows": [[round(x.dx_m, 3), round(x.dy_m, 3), round(math.degrees(x.dtheta_rad), 2),
                                round(x.dist_m, 3), int(x.level)] for x in samples]}
    out.write_text(json.dumps(doc))
    ux, vx, tx = sic.extent(YES)
    print(f"SIC from {len(samples)} views: Yes half-extent |dx/D| {ux:.2f}, |dy/D| {vx:.2f}, "
          f"|dtheta| {math.degrees(tx):.0f} deg; scaling {sic.scaling}; written to {out}")
    return 0
