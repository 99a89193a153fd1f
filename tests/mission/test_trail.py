"""The driven trail (`service.mission.trail`): steps between consecutive poses whose position sigma passes."""

import numpy as np

from service.mission.trail import driven_trail_m


class _Estimates:
    def __init__(self, poses: dict):
        self.poses = poses

    def estimate(self, key):
        p = self.poses.get(key.index)
        if p is None:
            return None
        x, y, sigma_m = p
        return np.array([x, y, 0.0]), np.diag([sigma_m ** 2, (0.5 * sigma_m) ** 2, 1e-4])


def test_steps_with_both_ends_known_are_the_trail():
    ctx = _Estimates({0: (0.0, 0.0, 0.01), 1: (0.0, 0.0, 0.01),  # a turn: no step
                      2: (1.0, 0.0, 0.05), 3: (2.0, 0.0, 0.30),  # an uncertain pose ends the step into it
                      4: (3.0, 0.0, 0.10), 5: (3.0, 1.0, 0.10), 7: (3.0, 2.0, 0.10)})  # X(6): no estimate
    segs = driven_trail_m(ctx, 7, max_sigma_m=0.2)
    np.testing.assert_allclose(segs, [[0.0, 0.0, 1.0, 0.0], [3.0, 0.0, 3.0, 1.0]])
    # the largest axis decides: a sigma of 0.3 m along x alone fails a 0.2 m gate
    assert driven_trail_m(_Estimates({0: (0.0, 0.0, 0.3), 1: (1.0, 0.0, 0.3)}), 1, 0.2).shape == (0, 4)
    assert driven_trail_m(ctx, 7, max_sigma_m=0.5).shape == (4, 4)  # 1-2, 2-3, 3-4, 4-5
