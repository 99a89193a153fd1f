"""The `World`: a loaded, validated world with its geometry queries and its changes."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from service.sim.world_geometry import build_faces, point_segment_distance, points_in_polygon
from service.sim.world_records import (
    CameraProfile,
    Change,
    Doorway,
    Face,
    FreeSpaceGrid,
    Obstacle,
    OdometryNoise,
    Room,
    Target,
    TextureSpec,
)


@dataclass(frozen=True, eq=False)
class World:
    """A loaded, validated world. Geometry in metres, world frame, z up, floor at z = 0."""

    path: Path
    name: str
    wall_height_m: float
    textures: dict[str, TextureSpec]
    floor_texture: str
    ceiling_texture: str
    rooms: tuple[Room, ...]
    obstacles: tuple[Obstacle, ...]
    doorways: tuple[Doorway, ...]
    cameras: dict[str, CameraProfile]
    odometry: OdometryNoise
    clearance_m: float
    start_pose: tuple[float, float, float]
    targets: tuple[Target, ...]
    changes: tuple[Change, ...] = ()
    lighting_gain: float = 1.0
    lighting_offset: float = 0.0
    seed: int = 0
    changed: bool = False
    _faces: list = field(default_factory=list, repr=False)

    # -------------------------------------------------------------- geometry
    def faces(self) -> list[Face]:
        """All visible faces: room walls (cut by doorways, facing inwards) and obstacle sides (facing out)."""
        if not self._faces:
            self._faces.extend(build_faces(self))
        return list(self._faces)

    def wall_segments(self) -> np.ndarray:
        """(N, 2, 2) wall segments (after doorway cuts), [i, 0] and [i, 1] the end points (x, y)."""
        segs = [(f.a, f.b) for f in self.faces() if f.owner.startswith("room:")]
        return np.asarray(segs, dtype=float).reshape(-1, 2, 2)

    def obstacle_segments(self) -> np.ndarray:
        """(M, 2, 2) obstacle footprint edges."""
        segs = [(f.a, f.b) for f in self.faces() if f.owner.startswith("obstacle:")]
        return np.asarray(segs, dtype=float).reshape(-1, 2, 2)

    def obstacle_footprints(self) -> list[np.ndarray]:
        """One (4, 2) CCW footprint per obstacle."""
        return [o.corners() for o in self.obstacles]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of all walls, metres."""
        pts = np.concatenate([np.asarray(r.points) for r in self.rooms])
        return (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))

    def distance_to_nearest(self, xy: np.ndarray) -> np.ndarray:
        """(N,) distance from (N, 2) points to the nearest wall or obstacle edge; negative inside an obstacle."""
        p = np.asarray(xy, dtype=float).reshape(-1, 2)
        segs = np.concatenate([self.wall_segments(), self.obstacle_segments()])
        d = point_segment_distance(p, segs).min(axis=1)
        for fp in self.obstacle_footprints():
            inside = points_in_polygon(p, fp)
            d[inside] = -np.maximum(d[inside], 1e-12)
        return d

    def inside_rooms(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: point inside at least one room polygon."""
        p = np.asarray(xy, dtype=float).reshape(-1, 2)
        inside = np.zeros(p.shape[0], bool)
        for r in self.rooms:
            inside |= points_in_polygon(p, np.asarray(r.points[:-1]))
        return inside

    def is_free(self, x: float, y: float, clearance_m: float | None = None) -> bool:
        """True when a robot centred at (x, y) is inside a room and at least `clearance_m` from walls/obstacles."""
        c = self.clearance_m if clearance_m is None else clearance_m
        p = np.array([[x, y]])
        d = self.distance_to_nearest(p)[0]
        return bool(self.inside_rooms(p)[0] and d >= c and d > 0.0)

    def free_space_mask(self, resolution_m: float, clearance_m: float | None = None) -> FreeSpaceGrid:
        """Grid of free robot-centre positions over `bounds` (see `is_free`)."""
        if resolution_m <= 0:
            raise ValueError("resolution_m must be positive")
        c = self.clearance_m if clearance_m is None else clearance_m
        x0, y0, x1, y1 = self.bounds
        nx, ny = int(math.ceil((x1 - x0) / resolution_m)), int(math.ceil((y1 - y0) / resolution_m))
        xs = x0 + (np.arange(nx) + 0.5) * resolution_m
        ys = y0 + (np.arange(ny) + 0.5) * resolution_m
        gx, gy = np.meshgrid(xs, ys)
        p = np.stack([gx.ravel(), gy.ravel()], axis=1)
        d = self.distance_to_nearest(p)
        free = self.inside_rooms(p) & (d >= c) & (d > 0.0)
        return FreeSpaceGrid(free.reshape(ny, nx), (x0, y0), float(resolution_m))

    def target(self, target_id: int) -> Target:
        for t in self.targets:
            if t.target_id == target_id:
                return t
        raise KeyError(f"world {self.name} has no target {target_id}")

    # --------------------------------------------------------------- changes
    def with_changes(self) -> World:
        """The world after its `[[changes]]` (moved obstacles, new textures, lighting)."""
        obstacles = {o.name: o for o in self.obstacles}
        rooms = {r.name: r for r in self.rooms}
        gain, offset = self.lighting_gain, self.lighting_offset
        for ch in self.changes:
            if ch.kind == "move_obstacle":
                o = obstacles[ch.obstacle]
                obstacles[o.name] = dataclasses.replace(
                    o, center=ch.center if ch.center is not None else o.center,
                    yaw_rad=ch.yaw_rad if ch.yaw_rad is not None else o.yaw_rad)
            elif ch.kind == "retexture":
                if ch.obstacle is not None:
                    o = obstacles[ch.obstacle]
                    obstacles[o.name] = dataclasses.replace(o, textures=(ch.texture,) * 4)
                else:
                    r = rooms[ch.room]
                    tex = list(r.wall_textures)
                    tex[ch.segment] = ch.texture
                    rooms[r.name] = dataclasses.replace(r, wall_textures=tuple(tex))
            elif ch.kind == "lighting":
                gain, offset = gain * ch.gain, offset + ch.offset
        return dataclasses.replace(
            self, rooms=tuple(rooms[r.name] for r in self.rooms),
            obstacles=tuple(obstacles[o.name] for o in self.obstacles),
            lighting_gain=gain, lighting_offset=offset, changes=(), changed=True, _faces=[])
