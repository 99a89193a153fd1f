"""Reading world files: the TOML loader with strict validation, and the shipped worlds.

Every problem raises one `WorldError` naming the file, the key path and what was expected.
"""

from __future__ import annotations

import logging
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from frontend.camera import PinholeCamera
from service.sim.textures import PROCEDURAL_KINDS
from service.sim.world_geometry import point_segment_distance, signed_area
from service.sim.world_model import World
from service.sim.world_records import (
    CLOSE_TOL_M,
    DOOR_ON_WALL_TOL_M,
    CameraProfile,
    Change,
    Doorway,
    Obstacle,
    OdometryNoise,
    Room,
    Target,
    TextureSpec,
    WorldError,
)

log = logging.getLogger("service.sim.world")

WORLDS_DIR = Path(__file__).resolve().parent.parent / "worlds"
SHIPPED_WORLDS = ("room", "two_rooms", "small", "l_room", "three_rooms", "corridor", "cluttered")


class _Reader:
    """Typed access to a TOML table with key paths for error messages and unknown-key detection."""

    def __init__(self, path: Path, table: dict, prefix: str):
        self.path, self.t, self.prefix = path, table, prefix
        self.used: set[str] = set()

    def k(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def err(self, key: str, problem: str) -> WorldError:
        return WorldError(self.path, self.k(key), problem)

    def get(self, key: str, types, what: str, default: Any = ..., *, required: bool = False):
        self.used.add(key)
        if key not in self.t:
            if default is ... or required:
                raise self.err(key, f"missing key; expected {what}")
            return default
        v = self.t[key]
        if isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
            raise self.err(key, f"expected {what}, got {type(v).__name__} {v!r}")
        if not isinstance(v, types):
            raise self.err(key, f"expected {what}, got {type(v).__name__} {v!r}")
        return v

    def num(self, key: str, default: Any = ..., *, positive: bool = False, nonneg: bool = False) -> float:
        what = "a positive number" if positive else ("a non-negative number" if nonneg else "a number")
        v = self.get(key, (int, float), what, default)
        if v is None and default is None:
            return None
        v = float(v)
        if not math.isfinite(v) or (positive and v <= 0) or (nonneg and v < 0):
            raise self.err(key, f"expected {what}, got {v!r}")
        return v

    def vec(self, key: str, n: int, default: Any = ..., *, positive: bool = False) -> tuple[float, ...]:
        what = f"an array of {n} {'positive ' if positive else ''}numbers"
        v = self.get(key, list, what, default)
        if v is default and default is not ...:
            return default
        if len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise self.err(key, f"expected {what}, got {v!r}")
        out = tuple(float(x) for x in v)
        if positive and any(x <= 0 for x in out):
            raise self.err(key, f"expected {what}, got {v!r}")
        return out

    def str_(self, key: str, default: Any = ...) -> str:
        return self.get(key, str, "a string", default)

    def table(self, key: str, default: Any = ...) -> _Reader:
        v = self.get(key, dict, "a table", {} if default is not ... else ...)
        return _Reader(self.path, v, self.k(key))

    def done(self) -> None:
        extra = sorted(set(self.t) - self.used)
        if extra:
            raise self.err(extra[0], f"unknown key (known here: {', '.join(sorted(self.used))})")


def _pose(r: _Reader, key: str) -> tuple[float, float, float]:
    """A pose table {x, y, theta_deg} -> (x, y, theta_rad)."""
    t = r.table(key)
    x, y = t.num("x"), t.num("y")
    th = math.radians(t.num("theta_deg", 0.0))
    t.done()
    return (x, y, th)


def _load_texture(path: Path, name: str, t: _Reader) -> TextureSpec:
    size = t.vec("size_m", 2, positive=True)
    has_file, has_proc = "file" in t.t, "procedural" in t.t
    if has_file == has_proc:
        raise t.err("file" if has_file else "procedural",
                    "expected exactly one of `file` (PNG/JPEG path) or `procedural` (kind)")
    spec: TextureSpec
    if has_file:
        rel = t.str_("file")
        fpath = (path.parent / rel).resolve()
        if fpath.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            raise t.err("file", f"expected a PNG or JPEG file, got {rel!r}")
        if not fpath.is_file():
            raise t.err("file", f"texture file not found: {fpath}")
        spec = TextureSpec(name, size, file=fpath)
    else:
        kind = t.str_("procedural")
        if kind not in PROCEDURAL_KINDS:
            raise t.err("procedural", f"expected one of {', '.join(PROCEDURAL_KINDS)}, got {kind!r}")
        seed = t.get("seed", int, "an integer", 0)
        ppm = t.num("px_per_m", 200.0, positive=True)
        if max(size) * ppm > 4096:
            raise t.err("px_per_m", f"texture would be {max(size) * ppm:.0f} px wide; expected at most 4096")
        spec = TextureSpec(name, size, procedural=kind, seed=seed, px_per_m=ppm)
    t.done()
    return spec


_CAMERA_DEFAULTS = dict(width_px=640, height_px=480, fx_px=500.0, fy_px=500.0, height_m=0.5, forward_offset_m=0.0,
                        pitch_deg=0.0, roll_deg=0.0, jitter_sigma_deg=0.0, k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0,
                        noise_sigma_dn=0.0, exposure_sigma=0.0)


def _load_camera(name: str, t: _Reader) -> CameraProfile:
    w = t.get("width_px", int, "a positive integer", _CAMERA_DEFAULTS["width_px"])
    h = t.get("height_px", int, "a positive integer", _CAMERA_DEFAULTS["height_px"])
    if w <= 0 or h <= 0:
        raise t.err("width_px", f"expected positive image size, got {w}x{h}")
    fx, fy = t.num("fx_px", 500.0, positive=True), t.num("fy_px", 500.0, positive=True)
    cx, cy = t.num("cx_px", (w - 1) / 2.0), t.num("cy_px", (h - 1) / 2.0)
    cam = PinholeCamera(
        width_px=w, height_px=h, fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy,
        height_m=t.num("height_m", 0.5, positive=True), forward_offset_m=t.num("forward_offset_m", 0.0),
        dist_coeffs=(t.num("k1", 0.0), t.num("k2", 0.0), t.num("p1", 0.0), t.num("p2", 0.0), t.num("k3", 0.0)),
        pitch_rad=math.radians(t.num("pitch_deg", 0.0)), roll_rad=math.radians(t.num("roll_deg", 0.0)))
    prof = CameraProfile(name, cam, jitter_sigma_rad=math.radians(t.num("jitter_sigma_deg", 0.0, nonneg=True)),
                         noise_sigma_dn=t.num("noise_sigma_dn", 0.0, nonneg=True),
                         exposure_sigma=t.num("exposure_sigma", 0.0, nonneg=True))
    t.done()
    return prof


def load_world(path: str | Path) -> World:
    """Load and validate a world file. Raises `WorldError` (file, key path, expectation) on any problem."""
    path = Path(path).resolve()
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise WorldError(path, "<file>", "world file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise WorldError(path, "<toml>", f"not valid TOML: {e}") from None
    r = _Reader(path, raw, "")
    name = r.str_("name", path.stem)
    r.str_("description", "")
    seed = r.get("seed", int, "an integer", 0)
    wall_h = r.num("wall_height_m", 2.5, positive=True)
    clearance = r.num("clearance_m", 0.25, nonneg=True)

    tex_r = r.table("textures")
    textures: dict[str, TextureSpec] = {}
    for tname in tex_r.t:
        textures[tname] = _load_texture(path, tname, tex_r.table(tname))
    tex_r.done()
    if not textures:
        raise r.err("textures", "expected at least one texture table [textures.<name>]")

    def tex_ref(rd: _Reader, key: str, default: Any = ...) -> str:
        v = rd.str_(key, default)
        if v not in textures:
            raise rd.err(key, f"unknown texture {v!r}; defined: {', '.join(textures)}")
        return v

    floor_tex = tex_ref(r, "floor_texture")
    ceiling_tex = tex_ref(r, "ceiling_texture")

    rooms_raw = r.get("rooms", list, "an array of tables [[rooms]]", required=True)
    if not rooms_raw:
        raise r.err("rooms", "expected at least one [[rooms]] entry")
    rooms = []
    for i, rr in enumerate(rooms_raw):
        if not isinstance(rr, dict):
            raise r.err(f"rooms[{i}]", "expected a table")
        t = _Reader(path, rr, f"rooms[{i}]")
        rname = t.str_("name", f"room{i}")
        pts = t.get("points", list, "an array of [x, y] points", required=True)
        if len(pts) < 4:
            raise t.err("points", f"expected a closed polyline of at least 4 points (last = first), got {len(pts)}")
        for j, p in enumerate(pts):
            if (not isinstance(p, list) or len(p) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)):
                raise t.err(f"points[{j}]", f"expected [x, y] numbers, got {p!r}")
        pts_t = tuple((float(p[0]), float(p[1])) for p in pts)
        if math.dist(pts_t[0], pts_t[-1]) > CLOSE_TOL_M:
            raise t.err("points", f"open polyline: last point {list(pts_t[-1])} must equal the first {list(pts_t[0])}")
        if abs(signed_area(np.asarray(pts_t[:-1]))) < 1e-6:
            raise t.err("points", "polyline encloses no area")
        for j in range(len(pts_t) - 1):
            if math.dist(pts_t[j], pts_t[j + 1]) < 1e-6:
                raise t.err(f"points[{j + 1}]", "repeated point: wall segments must have positive length")
        nseg = len(pts_t) - 1
        wt = t.get("wall_textures", (str, list), "a texture name or one texture name per segment", required=True)
        if isinstance(wt, str):
            wt = [wt] * nseg
        if len(wt) != nseg:
            raise t.err("wall_textures", f"expected {nseg} texture names (one per segment), got {len(wt)}")
        for j, w_ in enumerate(wt):
            if w_ not in textures:
                raise t.err(f"wall_textures[{j}]", f"unknown texture {w_!r}; defined: {', '.join(textures)}")
        t.done()
        rooms.append(Room(rname, pts_t, tuple(wt)))
    if len({rm.name for rm in rooms}) != len(rooms):
        raise r.err("rooms", "room names must be unique")

    obstacles = []
    for i, orr in enumerate(r.get("obstacles", list, "an array of tables [[obstacles]]", [])):
        t = _Reader(path, orr, f"obstacles[{i}]")
        oname = t.str_("name", f"box{i}")
        center = t.vec("center", 2)
        size = t.vec("size_m", 3, positive=True)
        yaw = math.radians(t.num("yaw_deg", 0.0))
        ot = t.get("textures", (str, list), "a texture name or 4 texture names", required=True)
        if isinstance(ot, str):
            ot = [ot] * 4
        if len(ot) != 4:
            raise t.err("textures", f"expected 4 texture names (one per side), got {len(ot)}")
        for j, w_ in enumerate(ot):
            if w_ not in textures:
                raise t.err(f"textures[{j}]", f"unknown texture {w_!r}; defined: {', '.join(textures)}")
        if size[2] > wall_h:
            raise t.err("size_m", f"obstacle height {size[2]} m exceeds wall_height_m {wall_h}")
        t.done()
        obstacles.append(Obstacle(oname, center, size, yaw, tuple(ot)))
    if len({o.name for o in obstacles}) != len(obstacles):
        raise r.err("obstacles", "obstacle names must be unique")

    doorways = []
    for i, dr in enumerate(r.get("doorways", list, "an array of tables [[doorways]]", [])):
        t = _Reader(path, dr, f"doorways[{i}]")
        d = Doorway(t.vec("center", 2), t.num("width_m", positive=True))
        t.done()
        on_wall = any(
            point_segment_distance(np.asarray([d.center]), np.asarray([[rm.points[j], rm.points[j + 1]]]))[0, 0]
            <= DOOR_ON_WALL_TOL_M for rm in rooms for j in range(len(rm.points) - 1))
        if not on_wall:
            raise WorldError(path, f"doorways[{i}].center", f"{list(d.center)} does not lie on any wall segment")
        doorways.append(d)

    cam_r = r.table("camera")
    cameras = {}
    for cname in cam_r.t:
        cameras[cname] = _load_camera(cname, cam_r.table(cname))
    cam_r.done()
    if "ideal" not in cameras:
        raise r.err("camera.ideal", "missing key; expected a table [camera.ideal]")
    for cname, prof in cameras.items():
        for o in obstacles:
            if o.size_m[2] <= prof.camera.height_m + 0.05:
                raise WorldError(path, f"obstacles.{o.name}.size_m", f"obstacle height {o.size_m[2]} m must exceed "
                                 f"camera.{cname}.height_m + 0.05 (box tops are not rendered)")

    o_r = r.table("odometry", {})
    odo = OdometryNoise(
        rot_per_rad=o_r.num("rot_sigma_per_rad", OdometryNoise.rot_per_rad, nonneg=True),
        rot_per_m=o_r.num("rot_sigma_per_m", OdometryNoise.rot_per_m, nonneg=True),
        rot_floor_rad=math.radians(o_r.num("rot_sigma_floor_deg", math.degrees(OdometryNoise.rot_floor_rad),
                                           nonneg=True)),
        dist_per_m=o_r.num("dist_sigma_per_m", OdometryNoise.dist_per_m, nonneg=True),
        dist_floor_m=o_r.num("dist_sigma_floor_m", OdometryNoise.dist_floor_m, nonneg=True))
    o_r.done()

    start = _pose(r, "start")
    targets = []
    for i, tr in enumerate(r.get("targets", list, "an array of tables [[targets]]", required=True)):
        t = _Reader(path, tr, f"targets[{i}]")
        tid = t.get("id", int, "an integer target id", required=True)
        x, y = t.num("x"), t.num("y")
        th = math.radians(t.num("theta_deg"))
        t.done()
        targets.append(Target(tid, x, y, th))
    if len({t.target_id for t in targets}) != len(targets):
        raise r.err("targets", "target ids must be unique")

    changes = []
    obs_names = {o.name for o in obstacles}
    room_by_name = {rm.name: rm for rm in rooms}
    for i, cr in enumerate(r.get("changes", list, "an array of tables [[changes]]", [])):
        t = _Reader(path, cr, f"changes[{i}]")
        kind = t.str_("kind")
        if kind == "move_obstacle":
            ob = t.str_("obstacle")
            if ob not in obs_names:
                raise t.err("obstacle", f"unknown obstacle {ob!r}; defined: {', '.join(sorted(obs_names))}")
            yaw = t.num("yaw_deg", None)
            ch = Change(kind, obstacle=ob, center=t.vec("center", 2, None),
                        yaw_rad=None if yaw is None else math.radians(yaw))
        elif kind == "retexture":
            tex = tex_ref(t, "texture")
            if "obstacle" in t.t:
                ob = t.str_("obstacle")
                if ob not in obs_names:
                    raise t.err("obstacle", f"unknown obstacle {ob!r}")
                ch = Change(kind, obstacle=ob, texture=tex)
            else:
                rn = t.str_("room")
                if rn not in room_by_name:
                    raise t.err("room", f"unknown room {rn!r}")
                seg = t.get("segment", int, "a segment index", required=True)
                if not 0 <= seg < len(room_by_name[rn].wall_textures):
                    raise t.err("segment", f"expected 0..{len(room_by_name[rn].wall_textures) - 1}, got {seg}")
                ch = Change(kind, room=rn, segment=seg, texture=tex)
        elif kind == "lighting":
            ch = Change(kind, gain=t.num("gain", 1.0, positive=True), offset=t.num("offset", 0.0))
        else:
            raise t.err("kind", f"expected one of move_obstacle, retexture, lighting; got {kind!r}")
        t.done()
        changes.append(ch)
    r.done()

    world = World(path=path, name=name, wall_height_m=wall_h, textures=textures, floor_texture=floor_tex,
                  ceiling_texture=ceiling_tex, rooms=tuple(rooms), obstacles=tuple(obstacles),
                  doorways=tuple(doorways), cameras=cameras, odometry=odo, clearance_m=clearance,
                  start_pose=start, targets=tuple(targets), changes=tuple(changes), seed=seed)
    # poses must be free: a target inside a wall or a box is a typo
    for i, tg in enumerate(world.targets):
        if not world.is_free(tg.x, tg.y, 0.0):
            raise WorldError(path, f"targets[{i}]",
                             f"target {tg.target_id} at ({tg.x}, {tg.y}) is not inside a room / is inside an obstacle")
    if not world.is_free(start[0], start[1], 0.0):
        raise WorldError(path, "start", f"start ({start[0]}, {start[1]}) is not inside a room / is inside an obstacle")
    log.debug("loaded world %s: %d faces, %d targets", name, len(world.faces()), len(targets))
    return world


def shipped_world_path(name: str) -> Path:
    """Path of a world shipped with the package: one of `SHIPPED_WORLDS` (service/worlds/FORMAT.md lists them)."""
    if name not in SHIPPED_WORLDS:
        raise ValueError(f"unknown shipped world {name!r}; expected one of {', '.join(SHIPPED_WORLDS)}")
    return WORLDS_DIR / f"{name}.toml"


def load_shipped_world(name: str) -> World:
    return load_world(shipped_world_path(name))
