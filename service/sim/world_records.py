"""World data types: the records a loaded world is made of (textures, faces, rooms, obstacles,
doorways, targets, camera profiles, odometry noise, changes, the free-space grid) and `WorldError`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from frontend.camera import PinholeCamera

CLOSE_TOL_M = 1e-9
DOOR_ON_WALL_TOL_M = 1e-6


class WorldError(ValueError):
    """A world file is invalid; the message names the file, the key path and what was expected."""

    def __init__(self, path: Path | str, key: str, problem: str):
        self.path, self.key, self.problem = str(path), key, problem
        super().__init__(f"{path}: {key}: {problem}")


# ----------------------------------------------------------------- records
@dataclass(frozen=True)
class TextureSpec:
    """One texture of the world's library.

    `size_m` = (width, height) in metres covered by one tile (tiles repeat);
    `px_per_m` the resolution a procedural texture is generated at.
    """

    name: str
    size_m: tuple[float, float]
    file: Path | None = None
    procedural: str | None = None
    seed: int = 0
    px_per_m: float = 200.0

    @property
    def key(self) -> tuple:
        """Hashable identity (for caching the decoded image)."""
        return (str(self.file) if self.file else None, self.procedural, self.seed, self.size_m, self.px_per_m)


@dataclass(frozen=True)
class Face:
    """One vertical textured rectangle, visible from its front only.

    Seen from the front, `a` is the left end and `b` the right end (so the
    front normal is (b - a) turned clockwise). Spans z in [0, height_m].
    Texture u runs from a (u=0) to b, v from the top; tiles anchor at a and the floor.
    """

    a: tuple[float, float]
    b: tuple[float, float]
    height_m: float
    texture: str
    owner: str  # "room:<name>:<segment>" or "obstacle:<name>:<face>"
    u0_m: float = 0.0  # texture u offset at a (continuity across door cuts)


@dataclass(frozen=True)
class Room:
    name: str
    points: tuple[tuple[float, float], ...]  # closed: last == first
    wall_textures: tuple[str, ...]  # one per segment


@dataclass(frozen=True)
class Obstacle:
    """A box standing on the floor: centre (x, y), size (length along yaw, width, height), yaw."""

    name: str
    center: tuple[float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float
    textures: tuple[str, str, str, str]

    def corners(self) -> np.ndarray:
        """(4, 2) footprint corners, counter-clockwise."""
        lx, ly = self.size_m[0] / 2.0, self.size_m[1] / 2.0
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        local = np.array([[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]])
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center)


@dataclass(frozen=True)
class Doorway:
    center: tuple[float, float]
    width_m: float


class Target(NamedTuple):
    target_id: int
    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class CameraProfile:
    """A camera as it really is (`camera`: with true mount tilt and lens) plus its sensor behaviour.

    `jitter_sigma_rad`: standard deviation of the extra pitch/roll from floor
    unevenness (a smooth seeded field over the floor); `noise_sigma_dn`: sensor
    noise in grey levels; `exposure_sigma`: relative per-image gain change.
    """

    name: str
    camera: PinholeCamera
    jitter_sigma_rad: float = 0.0
    noise_sigma_dn: float = 0.0
    exposure_sigma: float = 0.0

    @property
    def calibrated(self) -> PinholeCamera:
        """The calibration the robot ships with: intrinsics and distortion, tilt unknown (zero)."""
        return self.camera.with_tilt(0.0, 0.0)


@dataclass(frozen=True)
class OdometryNoise:
    """Thesis motion model noise (seed slide 32): sigma grows with |beta| and d.

    sigma_beta = rot_floor_rad + rot_per_rad * |beta| + rot_per_m * |d|   (if the motion is not zero)
    sigma_d    = dist_floor_m + dist_per_m * |d|                          (if d is not zero)
    """

    rot_per_rad: float = 0.02
    rot_per_m: float = 0.01
    rot_floor_rad: float = 0.002
    dist_per_m: float = 0.02
    dist_floor_m: float = 0.002

    def sigmas(self, beta_rad: float, dist_m: float) -> tuple[float, float]:
        """(sigma_beta_rad, sigma_dist_m) for a motion rotate beta, travel d."""
        moving = beta_rad != 0.0 or dist_m != 0.0
        sb = (self.rot_floor_rad + self.rot_per_rad * abs(beta_rad) + self.rot_per_m * abs(dist_m)) if moving else 0.0
        sd = (self.dist_floor_m + self.dist_per_m * abs(dist_m)) if dist_m != 0.0 else 0.0
        return sb, sd


@dataclass(frozen=True)
class Change:
    """One change applied after the target images are taken.

    kind "move_obstacle": `obstacle`, new `center` and/or `yaw_rad`;
    kind "retexture": `room`+`segment` or `obstacle` (all faces), new `texture`;
    kind "lighting": global `gain` and `offset` (grey levels).
    """

    kind: str
    obstacle: str | None = None
    room: str | None = None
    segment: int | None = None
    center: tuple[float, float] | None = None
    yaw_rad: float | None = None
    texture: str | None = None
    gain: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class FreeSpaceGrid:
    """Boolean occupancy of the world: mask[iy, ix] is True where a robot centre may be.

    Cell (iy, ix) has centre (origin_xy_m[0] + (ix + 0.5) * resolution_m, origin_xy_m[1] + (iy + 0.5) * resolution_m).
    """

    mask: np.ndarray
    origin_xy_m: tuple[float, float]
    resolution_m: float

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        ny, nx = self.mask.shape
        xs = self.origin_xy_m[0] + (np.arange(nx) + 0.5) * self.resolution_m
        ys = self.origin_xy_m[1] + (np.arange(ny) + 0.5) * self.resolution_m
        return xs, ys
