"""Planar geometry of a world: point-segment distances, point-in-polygon, faces cut by doorways."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from service.sim.world_records import DOOR_ON_WALL_TOL_M, Doorway, Face

if TYPE_CHECKING:
    from service.sim.world_model import World


def point_segment_distance(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(N, 2) points, (S, 2, 2) segments -> (N, S) distances."""
    if segs.shape[0] == 0:
        return np.full((p.shape[0], 1), np.inf)
    a, b = segs[None, :, 0, :], segs[None, :, 1, :]
    e = b - a
    ee = np.maximum((e * e).sum(-1), 1e-18)
    t = np.clip(((p[:, None, :] - a) * e).sum(-1) / ee, 0.0, 1.0)
    q = a + t[..., None] * e
    return np.linalg.norm(p[:, None, :] - q, axis=-1)


def points_in_polygon(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule; (N, 2) points, (M, 2) open polygon -> (N,) bool."""
    x, y = p[:, 0:1], p[:, 1:2]
    a = poly
    b = np.roll(poly, -1, axis=0)
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return ((cond & (x < xint)).sum(axis=1) % 2) == 1


def signed_area(pts: np.ndarray) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def build_faces(world: World) -> list[Face]:
    faces: list[Face] = []
    for room in world.rooms:
        pts = np.asarray(room.points[:-1], dtype=float)
        ccw = signed_area(pts) > 0
        n = len(pts)
        for i in range(n):
            p, q = pts[i], pts[(i + 1) % n]
            # interior on the left of p->q for CCW rooms: the front (right-hand side) of q->p
            a, b = (q, p) if ccw else (p, q)
            for a2, b2, u0 in cut_doorways(a, b, world.doorways):
                faces.append(Face(tuple(a2), tuple(b2), world.wall_height_m, room.wall_textures[i],
                                  f"room:{room.name}:{i}", u0))
    for ob in world.obstacles:
        c = ob.corners()
        for i in range(4):
            faces.append(Face(tuple(c[i]), tuple(c[(i + 1) % 4]), ob.size_m[2], ob.textures[i],
                              f"obstacle:{ob.name}:{i}"))
    return faces


def cut_doorways(a: np.ndarray, b: np.ndarray, doors: tuple[Doorway, ...]):
    """Split segment a->b by the doorways lying on it -> list of (a', b', u offset of a' in metres)."""
    e = b - a
    length = float(np.linalg.norm(e))
    intervals = []
    for d in doors:
        c = np.asarray(d.center)
        t = float(np.dot(c - a, e) / (length * length))
        off = np.linalg.norm(a + t * e - c)
        if off <= DOOR_ON_WALL_TOL_M and -1e-9 <= t <= 1 + 1e-9:
            s = t * length
            intervals.append((s - d.width_m / 2, s + d.width_m / 2))
    pieces, cur = [], 0.0
    for lo, hi in sorted(intervals):
        if lo > cur + 1e-9:
            pieces.append((cur, min(lo, length)))
        cur = max(cur, hi)
    if cur < length - 1e-9:
        pieces.append((cur, length))
    u = e / length
    return [(a + s0 * u, a + s1 * u, s0) for s0, s1 in pieces if s1 - s0 > 1e-6]
