"""Ray-cast camera: agrees with PinholeCamera.project_world, real feature density, deterministic, changes visible."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from service.sim.render import Renderer
from service.sim.robot import SimRobot

PROJECTION_TOL_PX = 0.5
MIN_SIFT_KEYPOINTS = 300
MIN_INLIERS_0_3_M = 100
CHECKER_SQUARE_M = 0.1
RATIO_TEST = 0.8
RANSAC_THRESHOLD_PX = 1.0


def _checker_corners_world(face, height_m: float) -> np.ndarray:
    """(N, 3) inner checker corners on a wall face (squares 0.1 m anchored at the face start and the floor)."""
    a, b = np.asarray(face.a), np.asarray(face.b)
    length = np.linalg.norm(b - a)
    e = (b - a) / length
    us = np.arange(1, int(length / CHECKER_SQUARE_M)) * CHECKER_SQUARE_M
    zs = np.arange(1, int(height_m / CHECKER_SQUARE_M)) * CHECKER_SQUARE_M
    uu, zz = np.meshgrid(us, zs)
    xy = a + uu.ravel()[:, None] * e
    return np.concatenate([xy, zz.ravel()[:, None]], axis=1)


def _detected_vs_projected(world, img, camera, wTb, margin_px=12):
    """Refine each projected checker corner with cornerSubPix from a 1 px offset start.

    Returns ((N, 3) world corners, (N, 2) detected pixels, (N,) detection - projection errors px).
    """
    faces = [f for f in world.faces() if f.texture == "checker"]
    pts = np.concatenate([_checker_corners_world(f, 1.6) for f in faces])
    px, vis = camera.project_world(pts, wTb)
    h, w = img.shape
    keep = (vis & (px[:, 0] > margin_px) & (px[:, 0] < w - margin_px)
            & (px[:, 1] > margin_px) & (px[:, 1] < h - margin_px))
    # corners near a face end (wall corner) or hidden by the box are not checker saddles
    for f in faces:
        for end in (f.a, f.b):
            endp, _ = camera.project_world(np.array([[end[0], end[1], 1.0]]), wTb)
            keep &= np.abs(px[:, 0] - endp[0, 0]) > margin_px
    pred = px[keep].astype(np.float32)
    start = (pred + np.float32([0.7, -0.6])).reshape(-1, 1, 2)
    ref = cv2.cornerSubPix(img, start.copy(), (4, 4), (-1, -1),
                           (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)).reshape(-1, 2)
    return pts[keep], ref, np.linalg.norm(ref - pred, axis=1)


POSES = [(2.0, 1.3, -math.pi / 2), (2.2, 1.5, -math.pi / 2 + 0.5), (2.6, 1.6, -0.6)]


@pytest.mark.parametrize("wTb", POSES)
def test_ideal_render_matches_pinhole_projection(test_world, wTb):
    cam = test_world.cameras["ideal"].camera
    img = Renderer(test_world, cam).render(wTb)
    _, _, err = _detected_vs_projected(test_world, img, cam, wTb)
    assert err.size >= 30
    assert np.max(err) <= PROJECTION_TOL_PX, (np.median(err), np.max(err))


@pytest.mark.parametrize("wTb", POSES[:2])
def test_realistic_render_matches_pinhole_projection(test_world, wTb):
    prof = test_world.cameras["realistic"]
    r = Renderer(test_world, prof)
    extra = (0.004, -0.003)  # a floor-unevenness tilt on top of the 3 deg / 1 deg mount
    img = r.render(wTb, extra_tilt_rad=extra)
    cam = r.true_camera(extra)
    pts, ref, err = _detected_vs_projected(test_world, img, cam, wTb)
    assert err.size >= 30
    assert np.max(err) <= PROJECTION_TOL_PX, (np.median(err), np.max(err))
    # the untilted model is off by pixels at the same corners: the check has teeth
    wrong, _ = prof.calibrated.project_world(pts, wTb)
    assert np.median(np.linalg.norm(wrong - ref, axis=1)) > 5 * PROJECTION_TOL_PX


def test_typical_view_has_enough_sift_keypoints(room_world):
    r = Renderer(room_world, room_world.cameras["ideal"])
    sift = cv2.SIFT_create()
    counts = [len(sift.detect(r.render((t.x, t.y, t.theta)), None)) for t in room_world.targets]
    counts.append(len(sift.detect(r.render(room_world.start_pose), None)))
    assert np.median(counts) >= MIN_SIFT_KEYPOINTS, counts
    assert min(counts) >= MIN_SIFT_KEYPOINTS, counts


def _inliers(img1, img2, K) -> int:
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(img1, None)
    k2, d2 = sift.detectAndCompute(img2, None)
    m = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [a for a, b in m if a.distance < RATIO_TEST * b.distance]
    p1 = np.float32([k1[g.queryIdx].pt for g in good])
    p2 = np.float32([k2[g.trainIdx].pt for g in good])
    E, mask = cv2.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, RANSAC_THRESHOLD_PX)
    return 0 if mask is None else int(mask.sum())


@pytest.mark.parametrize("profile", ["ideal", "realistic"])
def test_views_0_3_m_apart_match(room_world, profile):
    rb = SimRobot(room_world, profile, seed=3)
    t = room_world.target(2)
    a = rb.render_at((t.x, t.y, t.theta))
    b = rb.render_at((t.x - 0.3 * math.cos(t.theta + 0.4), t.y - 0.3 * math.sin(t.theta + 0.4), t.theta + 0.1))
    if profile == "realistic":
        cam = rb.camera
        # matching on distorted pixels: undistort keypoints' images first is the front end's job; here the
        # lens is mild enough near the centre that RANSAC on raw pixels still finds the bulk
        a = cv2.undistort(a, cam.K, cam.dist)
        b = cv2.undistort(b, cam.K, cam.dist)
    n = _inliers(a, b, rb.camera.K)
    assert n >= MIN_INLIERS_0_3_M, n


def test_render_is_deterministic_for_a_seed(room_world):
    r1 = SimRobot(room_world, "realistic", seed=5)
    r2 = SimRobot(room_world, "realistic", seed=5)
    r3 = SimRobot(room_world, "realistic", seed=6)
    a, b, c = r1.capture(), r2.capture(), r3.capture()
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)  # sensor noise / exposure differ
    assert np.abs(a.astype(int) - c.astype(int)).mean() < 20  # but it is the same scene


def test_clean_render_without_rng_is_repeatable_and_colour_matches_gray(room_world):
    r = Renderer(room_world, room_world.cameras["ideal"])
    pose = room_world.start_pose
    g1, g2 = r.render(pose), r.render(pose)
    assert np.array_equal(g1, g2)
    col = r.render_color(pose)
    assert col.shape == (480, 640, 3) and g1.shape == (480, 640) and g1.dtype == np.uint8
    assert np.abs(cv2.cvtColor(col, cv2.COLOR_BGR2GRAY).astype(int) - g1).mean() < 2.0


def test_changes_alter_the_scene_but_not_target_images(room_world):
    rb = SimRobot(room_world, "ideal", seed=0)
    before = rb.target_images()
    # look at the moved box and the retextured wall
    pose = (3.5, 1.5, math.atan2(3.2 - 1.5, 2.0 - 3.5))
    rb.teleport(pose)
    img0 = rb.render_at(pose, noisy=False)
    wall_pose = (4.6, 1.2, 0.0)
    wall0 = rb.render_at(wall_pose, noisy=False)
    rb.apply_changes()
    img1 = rb.render_at(pose, noisy=False)
    wall1 = rb.render_at(wall_pose, noisy=False)
    assert np.abs(img0.astype(int) - img1).mean() > 5
    # the blank plaster wall got posters: many more features
    sift = cv2.SIFT_create()
    assert len(sift.detect(wall1, None)) > 3 * max(10, len(sift.detect(wall0, None)))
    after = rb.target_images()
    for k in before:
        assert np.array_equal(before[k], after[k])


def test_save_world_views_writes_pngs(tmp_path):
    from service.sim.views import save_world_views
    from service.sim.world import load_world, shipped_world_path

    paths = save_world_views(load_world(shipped_world_path("small")), tmp_path)
    names = {p.name for p in paths}
    assert {"small_map.png", "small_target1.png", "small_start_realistic.png", "small_start_changed.png"} <= names
    for p in paths:
        img = cv2.imread(str(p))
        assert img is not None and img.std() > 5


def test_wall_texture_is_not_mirrored_or_flipped(write_world, minimal_world_text, tmp_path):
    """A texture's left/top must appear left/top on the wall seen from the room (u from a to b, v from the top)."""
    ramp = np.zeros((250, 400, 3), np.uint8)
    ramp[:, :, :] = np.linspace(0, 250, 400, dtype=np.uint8)[None, :, None]  # dark left -> bright right
    ramp[:25] = 255  # a white band along the top of the tile (z 2.25..2.5 m)
    cv2.imwrite(str(tmp_path / "ramp.png"), ramp)
    text = minimal_world_text.replace('procedural = "noise"\nseed = 3\nsize_m = [4.0, 2.5]',
                                      'file = "ramp.png"\nsize_m = [4.0, 2.5]')
    from service.sim.world import load_world

    w = load_world(write_world(text))
    cam = w.cameras["ideal"].camera.with_tilt(0.0, 0.0)
    from dataclasses import replace

    low = replace(cam, height_m=2.0)  # eye at 2 m, looking at the north wall (y = 4, texture "wall")
    r = Renderer(w, low)
    img = r.render((2.6, 1.0, math.pi / 2)).astype(float)  # the box stays left of column 40
    row = img[300]
    assert row[100] < row[320] < row[540]  # left of the wall darker than the right
    z_top_px, _ = low.project_world(np.array([[2.6, 4.0, 2.4]]), (2.6, 1.0, math.pi / 2))
    z_mid_px, _ = low.project_world(np.array([[2.6, 4.0, 2.0]]), (2.6, 1.0, math.pi / 2))
    assert img[int(z_top_px[0, 1]), 320] > 240 and img[int(z_mid_px[0, 1]), 320] < 200


@pytest.mark.parametrize("height_m, offset_m", [(0.35, 0.2), (0.8, -0.1)])
def test_projection_with_camera_height_and_forward_offset(test_world, height_m, offset_m):
    from dataclasses import replace

    cam = replace(test_world.cameras["ideal"].camera, height_m=height_m, forward_offset_m=offset_m)
    wTb = (2.3, 1.6, -math.pi / 2 + 0.3)
    img = Renderer(test_world, cam).render(wTb)
    _, _, err = _detected_vs_projected(test_world, img, cam, wTb)
    assert err.size >= 30 and np.max(err) <= PROJECTION_TOL_PX


def test_images_do_not_depend_on_call_order(room_world):
    a = SimRobot(room_world, "realistic", seed=9)
    b = SimRobot(room_world, "realistic", seed=9)
    ta = a.target_images()
    ca = a.capture()
    cb = b.capture()
    tb = b.target_images()
    assert np.array_equal(ca, cb)
    assert all(np.array_equal(ta[k], tb[k]) for k in ta)
