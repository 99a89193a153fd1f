import math

import numpy as np
import pytest

from visnav import se2


def test_wrap_angle_range_and_identity():
    for a in np.linspace(-20, 20, 401):
        w = se2.wrap_angle(a)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-12)
    assert se2.wrap_angle(math.pi) == -math.pi


def test_compose_inverse_between_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi)])
        b = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi)])
        rel = se2.between(a, b)
        back = se2.compose(a, rel)
        assert np.allclose(back[:2], b[:2], atol=1e-12)
        assert abs(se2.angle_diff(back[2], b[2])) < 1e-12
        ident = se2.compose(a, se2.inverse(a))
        assert np.allclose(ident, 0.0, atol=1e-12)


def test_compose_matches_gtsam():
    import gtsam
    a, b = (1.0, -2.0, 0.7), (0.3, 0.4, -2.5)
    ref = gtsam.Pose2(*a).compose(gtsam.Pose2(*b))
    got = se2.compose(a, b)
    assert np.allclose(got, [ref.x(), ref.y(), ref.theta()], atol=1e-12)


def test_transform_points_and_bearing():
    pose = (1.0, 2.0, math.pi / 2)
    pts = se2.transform_points(pose, np.array([[1.0, 0.0], [0.0, 1.0]]))
    assert np.allclose(pts, [[1.0, 3.0], [0.0, 2.0]])
    assert math.isclose(se2.bearing_to(pose, (1.0, 5.0)), 0.0, abs_tol=1e-12)


def test_as_pose_refuses_bad_shapes():
    with pytest.raises(ValueError, match="a pose is 3 finite numbers"):
        se2.as_pose([1.0, 2.0])
    with pytest.raises(ValueError):
        se2.as_pose([1.0, float("nan"), 0.0])
