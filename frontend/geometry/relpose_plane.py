"""The single-plane ambiguity: when the inliers lie on one vertical plane, two planar motions fit.

The plane's homography has two planar decompositions; the other one is refined too and one of them
wins by a sign test on the correspondences only one explains, by both 5-DOF refinements converging
to one solution, or by the truncated Sampson costs of the 5-DOF refinements; otherwise the answer is
ambiguous. Thresholds and their curves: docs/decisions/0017-plane-ambiguity.md.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from visnav.se2 import angle_diff, wrap_angle

from . import kernels
from .planar_essential import fit_planar_homography, homography_planar_poses, transfer_errors
from .relpose_config import RelPoseConfig
from .relpose_refine import angle_close, median, refine_general_cached, refine_rounds

log = logging.getLogger("frontend.geometry.relpose")


def resolve_plane_ambiguity(b, d, mask, fit, ra, rb, xa, xb, data, thr, f, m, config: RelPoseConfig, gcache,
                            events=None):
    """If the inliers fit one vertical plane, refine the homography's other planar decomposition and decide.

    Returns (b, d, mask, fit, alternative): the chosen solution and, when undecided, the other one as
    (bearing, dtheta, mask, fit) (None when decided or when there is no plane).
    events: a list that receives one record per refined alternative (the statistics the decision
    used; `bench/relpose.py --plane-curve` turns them into decision curves against the truth).
    """
    ambiguous_alt = None
    if events is None:
        events = []
    keep_thr = config.plane_test_factor * config.threshold_px / f
    if config.compiled:
        H, herr = kernels.plane_fit(xa, xb, np.nonzero(mask)[0], keep_thr, 2)
    else:
        H, herr = plane_homography_reference(xa[mask], xb[mask], keep_thr)
    if not median(herr) < keep_thr:
        return b, d, mask, fit, None
    for ab, ad in homography_planar_poses(H):
        if log.isEnabledFor(logging.DEBUG):
            log.debug("plane: homography pose (%.2f, %.2f) deg, current (%.2f, %.2f)", math.degrees(ab),
                      math.degrees(ad), math.degrees(b), math.degrees(d))
        if angle_close(ad, d) and (angle_close(ab, b) or angle_close(ab + math.pi, b)):
            continue
        explained = np.abs(data.residuals(ab, ad)) < thr
        m_alt = mask | explained
        b2, d2, mask2, fit2 = refine_rounds(ab, ad, m_alt, ra, rb, data, thr, False, config, m, rounds=2)
        merge = math.radians(config.plane_merge_deg)
        if fit2 is None or (angle_close(b2, b, merge) and angle_close(d2, d, merge)):
            # converged back to (or within the noise of) the current solution: one answer, unless the
            # homography's own solution explains the current inliers as well (the cost between the two is
            # nearly flat and the refinement slid over it; the slide picks the wrong one about 1 in 7)
            slid = _slid_alternative(b, d, ab, ad, mask, explained, merge, config)
            if slid is not None:
                events.append(slid)
            continue
        # sign test on the correspondences only one of the two explains (the off-plane points)
        only1, only2 = int(np.count_nonzero(mask & ~mask2)), int(np.count_nonzero(mask2 & ~mask))
        margin = config.plane_sign_test_z * math.sqrt(only1 + only2) + config.plane_sign_test_c
        ev = {"pose1": (b, d), "pose2": (b2, d2), "only1": only1, "only2": only2, "llr": math.nan}
        events.append(ev)
        if only2 - only1 >= margin:
            ev["decision"] = "sign: 2"
            b, d, mask, fit = b2, d2, mask2, fit2
            continue
        if only1 - only2 >= margin:
            ev["decision"] = "sign: 1"
            continue
        # then the 5-DOF refinements of both: small non-planar errors (mount, floor, renderer) bias the
        # planar costs, the general ones absorb them
        choice, lean, ev["llr"] = plane_choice_general(b, d, mask, b2, d2, mask2, xa, xb, thr, f, config, gcache)
        ev["decision"] = f"cost: {choice}"
        if log.isEnabledFor(logging.DEBUG):
            log.debug("plane alternative (%.1f, %.1f) deg vs (%.1f, %.1f): only-inliers %d vs %d, general choice %s",
                      math.degrees(b2), math.degrees(d2), math.degrees(b), math.degrees(d), only2, only1, choice)
        if choice == 2:
            b, d, mask, fit = b2, d2, mask2, fit2
        elif choice == 0:
            # undecided: the solution the 5-DOF costs lean to goes first
            if lean == 2:
                ambiguous_alt = (b, d, mask, fit)
                b, d, mask, fit = b2, d2, mask2, fit2
            else:
                ambiguous_alt = (b2, d2, mask2, fit2)
    return b, d, mask, fit, ambiguous_alt


def _slid_alternative(b, d, ab, ad, mask, explained, merge, config: RelPoseConfig) -> dict | None:
    """The plane event of a homography solution (ab, ad) the refinement slid back from: when it lies more than
    `merge` from the current (b, d) and explains `plane_slide_inlier_ratio` of the current inliers unrefined.
    Its bearing takes the sign nearer the current one (the Sampson error does not see the sign)."""
    if abs(angle_diff(ab + math.pi, b)) < abs(angle_diff(ab, b)):
        ab = wrap_angle(ab + math.pi)
    if angle_close(ab, b, merge) and angle_close(ad, d, merge):
        return None
    n_cur = int(np.count_nonzero(mask))
    n_alt = int(np.count_nonzero(explained & mask))
    if n_cur == 0 or n_alt < config.plane_slide_inlier_ratio * n_cur:
        return None
    return {"pose1": (b, d), "pose2": (float(ab), float(ad)), "only1": n_cur - n_alt, "only2": 0, "llr": math.nan,
            "decision": "slide"}


def plane_homography_reference(xam: np.ndarray, xbm: np.ndarray, keep_thr: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertical-plane homography of the inliers and its transfer errors (numpy reference of `kernels.plane_fit`)."""
    H, herr = fit_planar_homography(xam, xbm)
    used = None  # the points the current H was fitted on (None: all)
    for _ in range(2):  # the linear fit is not robust: refit on the points it transfers well
        keep = herr < keep_thr
        if keep.sum() < 8:
            break
        if (used is None and keep.all()) or (used is not None and np.array_equal(keep, used)):
            break  # the refit would use the same points: the same H
        H, _ = fit_planar_homography(xam[keep], xbm[keep])
        herr = transfer_errors(H, xam, xbm)
        used = keep
    return H, herr


def plane_choice_general(b1, d1, m1, b2, d2, m2, xa, xb, thr, f, config: RelPoseConfig, gcache
                         ) -> tuple[int, int, float]:
    """(choice, lean, llr): choice 1 or 2 is the planar solution the general refinements prefer, 0 undecided;
    lean (1 or 2) is the one with the lower 5-DOF cost even when undecided; llr the cost difference
    (C1 - C2) / sigma^2 (NaN when not computed). The threshold `plane_cost_test`:
    docs/decisions/0017-plane-ambiguity.md.
    """
    g1, g2 = (refine_general_cached(b, d, m, xa, xb, thr, f, config, gcache, 2)
              for b, d, m in ((b1, d1, m1), (b2, d2, m2)))
    if not (g1.valid and g2.valid):
        return 0, 1, math.nan
    if angle_close(g1.bearing_rad, g2.bearing_rad, math.radians(1.0)) and angle_close(g1.dtheta_rad, g2.dtheta_rad,
                                                                                    math.radians(0.5)):
        # both converge to one general solution: the planar one nearer to it
        e1 = abs(angle_diff(g1.bearing_rad, b1)) + abs(angle_diff(g1.dtheta_rad, d1))
        e2 = abs(angle_diff(g1.bearing_rad, b2)) + abs(angle_diff(g1.dtheta_rad, d2))
        return (1, 1, math.nan) if e1 <= e2 else (2, 2, math.nan)
    c1 = float(np.minimum(g1.residuals ** 2, thr * thr).sum())
    c2 = float(np.minimum(g2.residuals ** 2, thr * thr).sum())
    llr = (c1 - c2) / (min(g1.noise, g2.noise) ** 2)
    lean = 2 if llr > 0 else 1
    if llr > config.plane_cost_test:
        return 2, lean, llr
    if llr < -config.plane_cost_test:
        return 1, lean, llr
    return 0, lean, llr
