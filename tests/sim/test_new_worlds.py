"""The shipped worlds beyond room/two_rooms/small: each loads, has the shape it is named for, is
realistic for the robot (doors it fits through, every target reachable from the start), renders
textured views, and every target is recognised (Yes, best of all targets) from 0.3 m behind its pose
in the changed world, as the mission's search sees it (marked slow: 3-9 s per world on a busy machine)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from frontend.features import extract
from frontend.target_match import MatchLevel, TargetMatcher
from service.sim.render import Renderer
from service.sim.robot import SimRobot
from service.sim.textures import PROCEDURAL_KINDS
from service.sim.world import SHIPPED_WORLDS, World, load_world, shipped_world_path

NEW_WORLDS = ("l_room", "three_rooms", "corridor", "cluttered")
DOOR_WIDTH_M = (0.9, 1.4)
TARGET_DEPTH_M = (0.8, 3.5)
MIN_IMAGE_STD_DN = 15.0
GRID_M = 0.1
BACK_OFF_M = 0.3
NARROW_PASSAGE_M = 0.9


@pytest.fixture(scope="module", params=NEW_WORLDS)
def world(request) -> World:
    return load_world(shipped_world_path(request.param))


def _all_new() -> list[World]:
    return [load_world(shipped_world_path(n)) for n in NEW_WORLDS]


def _free_components(w: World) -> tuple[np.ndarray, callable]:
    """Connected components of the free robot-centre grid and a (x, y) -> label lookup."""
    grid = w.free_space_mask(GRID_M)
    _, labels = cv2.connectedComponents(grid.mask.astype(np.uint8), connectivity=4)

    def label(x: float, y: float) -> int:
        ix = int((x - grid.origin_xy_m[0]) / GRID_M)
        iy = int((y - grid.origin_xy_m[1]) / GRID_M)
        return int(labels[iy, ix]) if grid.mask[iy, ix] else 0

    return labels, label


def _reflex_corners(points) -> int:
    pts = np.asarray(points[:-1], float)
    area = 0.5 * float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
    n, reflex = len(pts), 0
    for i in range(n):
        a, b, c = pts[i - 1], pts[i], pts[(i + 1) % n]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        reflex += int(cross * area < -1e-9)
    return reflex


def _footprint_gap_m(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray]:
    """Smallest distance between two convex footprints (disjoint) and the midpoint of the closest pair."""
    best = (math.inf, np.zeros(2))
    for a_pts, b_pts in ((p, q), (q, p)):
        for v in a_pts:
            for i in range(len(b_pts)):
                s0, s1 = b_pts[i], b_pts[(i + 1) % len(b_pts)]
                e = s1 - s0
                t = float(np.clip(np.dot(v - s0, e) / np.dot(e, e), 0.0, 1.0))
                c = s0 + t * e
                d = float(np.linalg.norm(v - c))
                if d < best[0]:
                    best = (d, 0.5 * (v + c))
    return best


def test_new_worlds_are_shipped():
    assert set(NEW_WORLDS) <= set(SHIPPED_WORLDS)


def test_each_world_has_its_shape():
    lr, three, corr, clut = _all_new()
    assert len(lr.rooms) == 1 and _reflex_corners(lr.rooms[0].points) == 1 and not lr.doorways
    assert len(three.rooms) == 3 and len(three.doorways) == 2
    xs = sorted((min(p[0] for p in r.points), r.name) for r in three.rooms)
    assert [n for _, n in xs] == ["A", "B", "C"], "three rooms in a row along x"
    hall = corr.rooms[0]
    hx = [p[0] for p in hall.points]
    hy = [p[1] for p in hall.points]
    assert max(hx) - min(hx) >= 4 * (max(hy) - min(hy)), "the first room is a corridor"
    assert len(corr.rooms) >= 4 and len(corr.doorways) >= 3 and len(corr.targets) >= 10
    assert len(clut.rooms) == 1 and len(clut.obstacles) >= 6


def test_cluttered_has_a_narrow_passage_the_robot_fits_through():
    w = load_world(shipped_world_path("cluttered"))
    fps = w.obstacle_footprints()
    passages = []
    for i in range(len(fps)):
        for j in range(i + 1, len(fps)):
            gap, mid = _footprint_gap_m(fps[i], fps[j])
            if gap <= NARROW_PASSAGE_M and w.is_free(*mid):
                passages.append(gap)
    assert passages and 2 * w.clearance_m < min(passages) <= NARROW_PASSAGE_M


def test_doors_fit_the_robot_and_every_target_is_reachable(world):
    for d in world.doorways:
        assert DOOR_WIDTH_M[0] <= d.width_m <= DOOR_WIDTH_M[1]
        assert world.is_free(*d.center), f"doorway {d.center} too narrow for clearance {world.clearance_m}"
    _, label = _free_components(world)
    home = label(*world.start_pose[:2])
    assert home > 0
    for t in world.targets:
        assert world.is_free(t.x, t.y), f"target {t.target_id} not in free space"
        assert label(t.x, t.y) == home, f"target {t.target_id} not reachable from the start"
    changed = world.with_changes()
    _, label_c = _free_components(changed)
    home_c = label_c(*world.start_pose[:2])
    assert all(label_c(t.x, t.y) == home_c > 0 for t in world.targets), "a change blocks a target"


def test_new_worlds_vary_textures_doors_distances_and_changes():
    worlds = _all_new()
    kinds = {s.procedural or "file" for w in worlds for s in w.textures.values()}
    assert set(PROCEDURAL_KINDS) | {"file"} <= kinds
    widths = [d.width_m for w in worlds for d in w.doorways]
    assert min(widths) == DOOR_WIDTH_M[0] and max(widths) == DOOR_WIDTH_M[1] and len(set(widths)) >= 4
    depths = []
    for w in worlds:
        r = Renderer(w, w.cameras["ideal"])
        c = r.canvas.width_px // 2
        depths += [float(r.cast_columns((t.x, t.y, t.theta))[0][c, 0]) for t in w.targets]
    assert TARGET_DEPTH_M[0] <= min(depths) <= 1.0 and 3.0 <= max(depths) <= TARGET_DEPTH_M[1]
    used = set()
    for w in worlds:
        for ch in w.changes:
            used.add(f"{ch.kind}:{'obstacle' if ch.obstacle else 'room'}" if ch.kind == "retexture" else ch.kind)
    assert used == {"move_obstacle", "retexture:room", "retexture:obstacle", "lighting"}


def test_changes_change_the_world(world):
    after = world.with_changes()
    before_obs = {o.name: o for o in world.obstacles}
    for ch in world.changes:
        if ch.kind == "move_obstacle":
            o = next(o for o in after.obstacles if o.name == ch.obstacle)
            assert (o.center, o.yaw_rad) != (before_obs[o.name].center, before_obs[o.name].yaw_rad)
        elif ch.kind == "retexture" and ch.obstacle:
            assert next(o for o in after.obstacles if o.name == ch.obstacle).textures == (ch.texture,) * 4
        elif ch.kind == "retexture":
            assert next(r for r in after.rooms if r.name == ch.room).wall_textures[ch.segment] == ch.texture
    assert (after.lighting_gain, after.lighting_offset) != (1.0, 0.0)


@pytest.mark.parametrize("camera", ["ideal", "realistic"])
def test_views_from_start_and_targets_are_textured(world, camera):
    sim = SimRobot(world, camera, seed=0)
    img = sim.capture()
    assert img.shape == (480, 640) and img.std() > MIN_IMAGE_STD_DN
    for tid, im in sim.target_images().items():
        assert im.std() > MIN_IMAGE_STD_DN, f"target {tid} image std {im.std():.1f}"


MIN_OWN_VIEW = 0.5
"""share of a target view's columns whose texture no other object (obstacle, room) carries."""


@pytest.mark.parametrize("name", SHIPPED_WORLDS)
def test_no_target_view_is_a_copy_of_another_place(name):
    # a view made only of textures another object also carries exists again elsewhere: no image can tell the
    # two places apart, and a mission would be scored wrong for homing onto the copy
    w = load_world(shipped_world_path(name))
    faces = w.faces()
    objects: dict[str, set[str]] = {}
    for f in faces:
        obj = f.owner if f.owner.startswith("room:") else f.owner.rsplit(":", 1)[0]
        objects.setdefault(f.texture, set()).add(obj)
    r = Renderer(w, w.cameras["ideal"])
    for t in w.targets:
        depth, face, _ = r.cast_columns((t.x, t.y, t.theta))
        seen = [faces[i].texture for i in face[np.isfinite(depth[:, 0]), 0]]
        own = float(np.mean([len(objects[x]) == 1 for x in seen]))
        assert own >= MIN_OWN_VIEW, f"{name} target {t.target_id}: {own:.0%} of its view is on unshared textures"


@pytest.mark.slow
def test_every_target_recognised_from_behind_after_the_changes(world):
    sim = SimRobot(world, "ideal", seed=0)
    feats = {tid: extract(im) for tid, im in sim.target_images().items()}
    matcher = TargetMatcher(feats, sim.camera)
    sim.apply_changes()
    for t in world.targets:
        back = (t.x - BACK_OFF_M * math.cos(t.theta), t.y - BACK_OFF_M * math.sin(t.theta), t.theta)
        assert sim.world.is_free(back[0], back[1]), f"target {t.target_id}: the pose behind it is not free"
        res = matcher.match(extract(sim.render_at(back)))
        best = res[0]
        assert best.target_id == t.target_id and best.level is MatchLevel.YES, \
            f"target {t.target_id}: best {best.target_id} {best.level.name} score {best.score}"
