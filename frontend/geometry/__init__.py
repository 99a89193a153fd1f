"""Two-view geometry of the planar robot (seed slides 11-15).

- `relpose`: the pipeline, `estimate_relative_pose` -> `RelativePoseEstimate`; its stages in
  `relpose_config`, `relpose_result`, `relpose_planar`, `relpose_plane`, `relpose_model`, `relpose_refine`.
- `planar_essential`: the 4-entry planar essential matrix, 2-point minimal and linear 3-point solvers,
  Sampson error and Jacobian, cheirality, the single-plane (homography) ambiguity.
- `prosac`: PROSAC (Chum & Matas 2005) and plain RANSAC, generic over a batched solver.
- `refine`: Levenberg-Marquardt over (bearing, dtheta) and the Gauss-Newton covariance.
- `general`: PoseLib 5-point estimate reduced to (bearing, dtheta) with covariance.
- `crlb`: Cramer-Rao bound of (bearing, dtheta).
- `tilt`: mount tilt (pitch, roll) from rotation axes seen in the camera frame.
- `kernels` (`kernels_planar`, `kernels_general`, `kernels_plane`): the compiled (numba) hot loops of
  the above; each has its numpy/PoseLib reference (`RelPoseConfig(compiled=False)` runs the references;
  tests compare both).
"""

from .prosac import Sampler
from .relpose import (
                      MotionModel,
                      PlanarAlternative,
                      RelativePoseEstimate,
                      RelativePoseResult,
                      RelPoseConfig,
                      Solver,
                      estimate_planar_relative_pose,
                      estimate_relative_pose,
                      relative_pose_from_pixels,
)

__all__ = ["MotionModel", "PlanarAlternative", "RelativePoseEstimate", "RelativePoseResult", "RelPoseConfig", "Solver",
           "Sampler", "estimate_planar_relative_pose", "estimate_relative_pose", "relative_pose_from_pixels"]
