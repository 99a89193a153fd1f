"""Model doubt in the reported covariance: what the Gauss-Newton covariance of the chosen model cannot see.

The covariance of a fit (`covariance_from_fit`, `general_covariance`) assumes the model holds and the
pixel noise is independent; it shrinks as 1/sqrt(inliers). Rendered and real views break both (tilt,
renderer and SIFT errors common to many matches), and a chosen basin can be the wrong one. Three
measured doubts are added to the covariance of (bearing, dtheta), each only where the pipeline
computed it anyway (docs/decisions/0032-relpose-model-doubt.md):

- model: delta delta^T with delta = the answer minus the 5-DOF refinement from the planar answer on the
  same matches (`relpose_model.mismatch_check`): how far the data pull the answer once the planar
  constraint is released (the tilt / systematic error the planar fit absorbs into a tight sigma);
- plane: p (1 - p) delta_alt delta_alt^T for each single-plane decision the 5-DOF cost test made
  (`relpose_plane`), delta_alt the difference of its two planar solutions and p its measured error
  rate (the variance of the two-point mixture the decision collapses);
- undecided plane, general answer: the same with p = `doubt_plane_undecided_p` when the plane test left
  the two solutions undecided and the 5-point estimate picked one (the 5-DOF essential matrix is
  degenerate on one plane: it picks wrongly about a third of the time);
- slid plane: the same with p = `doubt_plane_slide_p` for a homography solution the refinement slid back
  from to the current one while it explains the current inliers as they are (the cost between the two is
  nearly flat; the current one is the wrong one about 1 in 7);
- rotation only: (median parallax / f)^2 on dtheta of a pure-rotation answer (the parallax the
  rotation-only fit leaves unexplained, from the camera's mount offset or a short move).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from visnav.se2 import angle_diff

from .relpose_config import RelPoseConfig
from .relpose_refine import cov_terms
from .relpose_result import MotionModel, RelativePoseEstimate


def doubt_covariance(est: RelativePoseEstimate, f: float, config: RelPoseConfig) -> np.ndarray:
    """(2, 2) covariance of (bearing, dtheta) the model doubts add to `est`'s (zeros when none applies)."""
    D = np.zeros((2, 2))
    diag = est.diagnostics
    if not est.bearing_valid:
        par = diag.get("parallax_px_median", math.nan)
        if config.doubt_rotation_parallax and math.isfinite(par):
            D[1, 1] += (par / f) ** 2
        return D
    lg = diag.get("local_general")
    if config.doubt_model and lg is not None and all(math.isfinite(v) for v in lg):
        d = np.array([angle_diff(est.bearing_rad, lg[0]), angle_diff(est.dtheta_rad, lg[1])])
        D += np.outer(d, d)
    p, pu, ps = config.doubt_plane_cost_p, config.doubt_plane_undecided_p, config.doubt_plane_slide_p
    for ev in diag.get("plane_events", ()):
        decision = str(ev.get("decision", ""))
        if not (decision.startswith("cost: ") or decision == "slide"):
            continue
        (b1, d1), (b2, d2) = ev["pose1"], ev["pose2"]
        d = np.array([angle_diff(b2, b1), angle_diff(d2, d1)])
        if decision == "slide":
            D += ps * (1.0 - ps) * np.outer(d, d)
        elif decision != "cost: 0":
            D += p * (1.0 - p) * np.outer(d, d)
        elif est.model == MotionModel.GENERAL:
            D += pu * (1.0 - pu) * np.outer(d, d)  # an undecided plane the 5-point estimate picked
    return D


def with_model_doubt(est: RelativePoseEstimate, f: float, config: RelPoseConfig) -> RelativePoseEstimate:
    """`est` with the model doubts added to its covariance (an invalid estimate is returned as it is).

    The Gauss-Newton sigmas stay in diagnostics (`fit_sigma_bearing_rad`, `fit_sigma_dtheta_rad`).
    """
    if not est.valid:
        return est
    D = doubt_covariance(est, f, config)
    if not np.any(D):
        return est
    C = est.covariance
    if not est.bearing_valid:
        C = np.array([[0.0, 0.0], [0.0, est.sigma_dtheta_rad ** 2]])
    sb, sd, corr = cov_terms(C + D)
    diag = dict(est.diagnostics)
    diag.update(fit_sigma_bearing_rad=est.sigma_bearing_rad, fit_sigma_dtheta_rad=est.sigma_dtheta_rad)
    if not est.bearing_valid:
        return replace(est, sigma_dtheta_rad=sd, diagnostics=diag)
    return replace(est, sigma_bearing_rad=sb, sigma_dtheta_rad=sd, correlation=corr, diagnostics=diag)
