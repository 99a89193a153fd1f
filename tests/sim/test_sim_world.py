"""World files: shipped worlds load, bad files give one clear error naming file and key, geometry helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.sim.world import SHIPPED_WORLDS, WorldError, load_world, shipped_world_path

TARGET_WALL_DISTANCE_M = (0.8, 3.5)


@pytest.mark.parametrize("name", SHIPPED_WORLDS)
def test_shipped_worlds_load_with_both_camera_profiles(name):
    w = load_world(shipped_world_path(name))
    assert {"ideal", "realistic"} <= set(w.cameras)
    real = w.cameras["realistic"]
    assert math.isclose(math.degrees(real.camera.pitch_rad), 3.0)
    assert math.isclose(math.degrees(real.camera.roll_rad), 1.0)
    assert real.camera.dist_coeffs[:2] == (-0.25, 0.08)
    assert real.calibrated.pitch_rad == 0.0 and real.calibrated.dist_coeffs == real.camera.dist_coeffs
    assert w.cameras["ideal"].camera.width_px == 640 and w.cameras["ideal"].camera.fx_px == 500.0
    assert w.wall_segments().shape[1:] == (2, 2)
    assert w.is_free(*w.start_pose[:2])
    for t in w.targets:
        assert w.is_free(t.x, t.y), f"target {t.target_id} not free"


def test_shipped_world_sizes():
    room = load_world(shipped_world_path("room"))
    x0, y0, x1, y1 = room.bounds
    assert (x1 - x0, y1 - y0) == (6.0, 8.0)
    assert len(room.obstacles) == 2 and len(room.targets) == 4
    two = load_world(shipped_world_path("two_rooms"))
    assert len(two.rooms) == 2 and len(two.doorways) == 1 and len(two.targets) == 6
    small = load_world(shipped_world_path("small"))
    assert len(small.targets) >= 2 and len(small.obstacles) == 1


@pytest.mark.parametrize("name", SHIPPED_WORLDS)
def test_targets_face_textured_walls_within_reach(name):
    from service.sim.render import Renderer

    w = load_world(shipped_world_path(name))
    r = Renderer(w, w.cameras["ideal"])
    faces = w.faces()
    for t in w.targets:
        depth, face, _ = r.cast_columns((t.x, t.y, t.theta))
        centre = r.canvas.width_px // 2
        assert TARGET_WALL_DISTANCE_M[0] <= depth[centre, 0] <= TARGET_WALL_DISTANCE_M[1], t
        spec = w.textures[faces[face[centre, 0]].texture]
        assert spec.procedural not in ("plain", "stripes"), t


def _expect_error(path, key_fragment: str, what_fragment: str):
    with pytest.raises(WorldError) as ei:
        load_world(path)
    msg = str(ei.value)
    assert str(path) in msg, msg
    assert key_fragment in ei.value.key, msg
    assert what_fragment in msg, msg
    return ei.value


def test_missing_key_names_file_and_key(write_world, minimal_world_text):
    p = write_world(minimal_world_text.replace('size_m = [0.6, 0.6, 1.0]\n', ''))
    _expect_error(p, "obstacles[0].size_m", "missing key")


def test_wrong_type_names_file_and_key(write_world, minimal_world_text):
    p = write_world(minimal_world_text.replace("clearance_m = 0.3", 'clearance_m = "wide"'))
    _expect_error(p, "clearance_m", "expected a non-negative number")


def test_open_polyline_is_rejected(write_world, minimal_world_text):
    p = write_world(minimal_world_text.replace("[0.0, 4.0], [0.0, 0.0]]", "[0.0, 4.0], [0.0, 0.5]]"))
    _expect_error(p, "rooms[0].points", "open polyline")


def test_missing_texture_file_is_rejected(write_world, minimal_world_text):
    p = write_world(minimal_world_text.replace('procedural = "noise"\nseed = 3', 'file = "textures/nope.png"'))
    err = _expect_error(p, "textures.wall.file", "texture file not found")
    assert "nope.png" in str(err)


def test_unknown_key_is_rejected(write_world, minimal_world_text):
    p = write_world(minimal_world_text.replace("clearance_m = 0.3", "clearance_m = 0.3\nclearence = 1"))
    _expect_error(p, "clearence", "unknown key")


def test_unknown_texture_reference_is_rejected(write_world, minimal_world_text):
    p = write_world(minimal_world_text.replace('wall_textures = ["checker", "checker", "wall", "wall"]',
                                          'wall_textures = ["checker", "checker", "wall", "wal"]'))
    _expect_error(p, "rooms[0].wall_textures[3]", "unknown texture")


def test_target_inside_obstacle_is_rejected(write_world, minimal_world_text):
    p = write_world(minimal_world_text.replace("x = 2.0\ny = 1.2", "x = 1.0\ny = 3.0"))
    _expect_error(p, "targets[0]", "inside an obstacle")


def test_file_texture_and_invalid_toml(write_world, tmp_path, minimal_world_text):
    import cv2

    cv2.imwrite(str(tmp_path / "t.png"), np.full((40, 60, 3), 128, np.uint8))
    p = write_world(minimal_world_text.replace('procedural = "noise"\nseed = 3', 'file = "t.png"'))
    w = load_world(p)
    assert w.textures["wall"].file == (tmp_path / "t.png").resolve()
    bad = write_world("name = [", name="bad.toml")
    _expect_error(bad, "<toml>", "not valid TOML")


def test_free_space_and_clearance(test_world):
    w = test_world
    assert w.is_free(2.0, 2.0)
    assert not w.is_free(0.1, 2.0)  # 0.1 m from the wall, clearance 0.3
    assert w.is_free(0.1, 2.0, clearance_m=0.05)
    assert not w.is_free(1.0, 3.0, 0.0)  # inside the box
    assert not w.is_free(5.0, 2.0, 0.0)  # outside the room
    grid = w.free_space_mask(0.1)
    xs, ys = grid.cell_centers()
    assert grid.mask.shape == (40, 40)
    iy, ix = np.nonzero(grid.mask)
    d = w.distance_to_nearest(np.stack([xs[ix], ys[iy]], 1))
    assert d.min() >= 0.3
    # free area ~ (4 - 0.6)^2 minus the inflated box
    assert 9.0 < grid.mask.sum() * 0.01 < 11.6


def test_doorway_cuts_both_rooms_walls():
    w = load_world(shipped_world_path("two_rooms"))
    segs = w.wall_segments()
    on_shared = [s for s in segs if np.allclose(s[:, 0], 6.0)]
    # each room's shared wall is split around the 1.2 m door at y = 3 (B's also at y=4.5 by the polyline)
    covered = [np.sort(s[:, 1]) for s in on_shared]
    for lo, hi in covered:
        assert hi <= 2.4 + 1e-9 or lo >= 3.6 - 1e-9
    assert w.is_free(6.0, 3.0)  # the doorway centre is passable
    assert not w.is_free(6.0, 1.0)  # on the wall below the door


def test_changes_move_obstacle_and_retexture(room_world):
    w2 = room_world.with_changes()
    assert w2.changed and not w2.changes
    b1 = {o.name: o for o in w2.obstacles}["box1"]
    assert b1.center == (2.3, 3.5)
    assert w2.rooms[0].wall_textures[1] == "posters_new"
    assert w2.lighting_gain == pytest.approx(0.85) and w2.lighting_offset == pytest.approx(8.0)
    assert room_world.rooms[0].wall_textures[1] == "plaster"  # original untouched
