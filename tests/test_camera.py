"""Camera model: projection conventions, distortion round trip, tilt rays."""

import math

import numpy as np
import pytest

from frontend.camera import CameraModelError, PinholeCamera

DISTORTION_ROUND_TRIP_PX = 0.01


def test_point_straight_ahead_projects_to_principal_point():
    cam = PinholeCamera(height_m=0.5)
    u, ok = cam.project_world(np.array([[3.0, 0.0, 0.5]]), (0.0, 0.0, 0.0))
    assert ok[0]
    np.testing.assert_allclose(u[0], [cam.cx_px, cam.cy_px], atol=1e-9)


def test_left_and_up_in_body_map_to_left_and_up_in_image():
    cam = PinholeCamera(height_m=0.5)
    u, _ = cam.project_world(np.array([[2.0, 1.0, 1.5]]), (0.0, 0.0, 0.0))
    assert u[0, 0] < cam.cx_px and u[0, 1] < cam.cy_px
    np.testing.assert_allclose(u[0], [cam.cx_px - 500 * 0.5, cam.cy_px - 500 * 0.5], atol=1e-9)


def test_robot_heading_rotates_view():
    cam = PinholeCamera()
    u, ok = cam.project_world(np.array([[0.0, 3.0, 0.5]]), (0.0, 0.0, math.pi / 2))
    assert ok[0]
    np.testing.assert_allclose(u[0], [cam.cx_px, cam.cy_px], atol=1e-9)


def test_distortion_round_trip():
    cam = PinholeCamera(dist_coeffs=(-0.25, 0.08, 0.001, -0.0005, 0.0))
    rng = np.random.default_rng(0)
    xn = rng.uniform([-0.6, -0.45], [0.6, 0.45], size=(500, 2))
    px = cam.distort_normalized(xn) * [cam.fx_px, cam.fy_px] + [cam.cx_px, cam.cy_px]
    back = cam.undistort_pixels(px)
    err_px = np.abs(back - xn).max() * cam.fx_px
    assert err_px < DISTORTION_ROUND_TRIP_PX


def test_tilted_camera_rays_return_to_level_frame():
    cam = PinholeCamera(pitch_rad=math.radians(3), roll_rad=math.radians(1), dist_coeffs=(-0.25, 0.08, 0, 0, 0))
    pts_i = np.array([[0.3, -0.2, 2.0], [-0.5, 0.1, 3.0], [0.0, 0.0, 1.0]])
    px, ok = cam.project_ideal(pts_i)
    assert ok.all()
    rays = cam.pixels_to_ideal_rays(px)
    np.testing.assert_allclose(rays, pts_i / np.linalg.norm(pts_i, axis=1, keepdims=True), atol=1e-7)


def test_bad_parameters_are_refused():
    with pytest.raises(CameraModelError, match="focal"):
        PinholeCamera(fx_px=-1.0)
    with pytest.raises(CameraModelError, match="finite"):
        PinholeCamera(height_m=float("nan"))
    with pytest.raises(CameraModelError, match="finite"):
        PinholeCamera().undistort_pixels(np.array([[np.nan, 1.0]]))


def test_principal_point_defaults_to_the_image_centre():
    """cx, cy follow the image size when not given (pixel centres at integers), and stay when given."""
    cam = PinholeCamera(width_px=1280, height_px=720, fx_px=900.0, fy_px=900.0)
    assert (cam.cx_px, cam.cy_px) == (639.5, 359.5)
    assert (PinholeCamera().cx_px, PinholeCamera().cy_px) == (319.5, 239.5)
    assert PinholeCamera(width_px=800, cx_px=410.0).cx_px == 410.0
    # a point straight ahead lands on the centre of the larger image
    u, ok = cam.project_world(np.array([[3.0, 0.0, cam.height_m]]), (0.0, 0.0, 0.0))
    assert ok[0]
    np.testing.assert_allclose(u[0], [639.5, 359.5], atol=1e-9)
    same = PinholeCamera.from_size(1280, 720, 900.0)
    assert same == cam


def test_camera_errors_are_visnav_errors():
    from visnav.errors import VisnavError

    with pytest.raises(VisnavError):
        PinholeCamera(width_px=0)
