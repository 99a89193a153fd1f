"""Two-view geometry of the planar robot (seed slides 11-15; issues 3 and 7).

- `planar_essential`: the 4-entry planar essential matrix, 2-point minimal and linear 3-point solvers,
  Sampson error and Jacobian, cheirality, the single-plane (homography) ambiguity.
- `prosac`: PROSAC (Chum & Matas 2005) and plain RANSAC, generic over a batched solver.
- `refine`: Levenberg-Marquardt over (bearing, dtheta) and the Gauss-Newton covariance.
- `relpose`: the pipeline, `estimate_planar_relative_pose` -> `RelativePoseResult`.
- `general`: PoseLib 5-point fallback reduced to (bearing, dtheta) with covariance.
- `crlb`: Cramer-Rao bound of (bearing, dtheta).
- `tilt`: mount tilt (pitch, roll) from rotation axes seen in the camera frame.
- `kernels`: the compiled (numba) hot loops of the above; each has its numpy/PoseLib reference
  (`RelPoseConfig(compiled=False)` runs the references; tests compare both).
"""

from .relpose import (RelativePoseResult, RelPoseConfig, Solver, estimate_planar_relative_pose,
                      relative_pose_from_pixels)
from .prosac import Sampler

__all__ = ["RelativePoseResult", "RelPoseConfig", "Solver", "Sampler", "estimate_planar_relative_pose",
           "relative_pose_from_pixels"]
