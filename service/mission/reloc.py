"""Stop relocalisation (seed slides 11-15, 30): each stop's images tied to keyframes by relative poses.

Why the thresholds have their values: `docs/decisions/0010-stop-relocalisation.md`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from factors.measurements import NodeKey
from factors.policy import MeasurementSource, relative_pose_measurement, rotation_measurement
from frontend.features import Features
from frontend.target_match import relpose_between
from service.mission.stereo import alternatives_agree
from service.mission.visual_odometry import rotation_between
from visnav.errors import VisnavError
from visnav.se2 import wrap_angle, wrap_angles

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RelocConfig:
    """Thresholds of the stop relocalisation (`StopRelocaliser`); sigma floors: `factors.policy`."""

    min_inliers: int = 40
    """a keyframe relative pose needs this many inliers (wrong poses were seen with up to ~14)."""
    consensus_tol_deg: float = 2.0
    """keyframe answers whose implied stop heading is further than this from their median are dropped."""
    min_agree: int = 2
    max_heading_diff_deg: float = 40.0
    max_dist_m: float = 5.0
    keyframes_per_image: int = 2
    """keyframes tried per stop image, nearest first, until one answers."""
    min_bearing_baseline_m: float = 0.5
    bearing_gate_deg: float = 10.0
    """bearing used when within this (plus 3 sigma of the predicted bearing) of the prediction."""
    panorama_tol_deg: float = 3.0
    """consecutive stop images (same position, 30 degrees apart): vision dtheta within this of odometry's."""
    keyframe_sigma_m: float = 0.12
    keyframe_sigma_deg: float = 1.0
    """stop images become keyframes when their position / heading 1-sigma is below these."""


@dataclass(frozen=True)
class Keyframe:
    """An image whose pose node the estimator holds: a room-estimation image or a well-localised stop image."""

    key: NodeKey
    features: Features = field(repr=False)
    image: np.ndarray | None = field(default=None, repr=False, compare=False)
    """the grayscale image the features came from (kept for the stored map: `service.map_store`)."""


@dataclass(frozen=True)
class RelocReport:
    """What one stop's relocalisation added: panorama links, keyframe links, the heading correction (rad)."""

    panorama_links: int
    keyframe_links: int
    candidates: int
    heading_correction_rad: float
    reason: str


def heading_sigma_rad(cov) -> float:
    c = np.asarray(cov, float)
    return math.sqrt(max(float(c[2, 2]), 0.0))


def position_sigma_m(cov) -> float:
    c = np.asarray(cov, float)[:2, :2]
    return math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (c + c.T)).max()), 0.0))


def heading_consensus(offsets_rad, tol_rad: float) -> tuple[float, np.ndarray]:
    """(median offset, mask of the offsets within tol of it); offsets are small wrapped angles."""
    o = np.asarray(offsets_rad, float)
    if o.size == 0:
        return math.nan, np.zeros(0, bool)
    med = float(np.median(o))
    return med, np.abs(wrap_angles(o - med)) < tol_rad


class StopRelocaliser:
    """Bounds odometry drift during the search with relative poses between images (seed slides 11-15, 30).

    Every 30-degree rotation at a stop costs heading (2 % of the angle, slide
    32), so after a few stops the estimate can be a metre off and the coverage
    marks the wrong part of the configuration space as searched
    (`docs/decisions/0010-stop-relocalisation.md`). After each stop:
    1. panorama: consecutive images at the stop are a pure rotation; their
       dtheta from vision (`rotation_between`, gated against odometry) makes
       the stop rigid;
    2. keyframes: every image is matched with the nearest keyframes of
       similar heading (room-estimation images, earlier well-localised stop
       images); each answer implies the stop's heading; only answers agreeing
       with their median (a consensus, so one confident wrong pose cannot
       pull the estimate) become relative-pose measurements, with the
       bearing when it is within a gate of the prediction.
    Stop images localised well enough become keyframes themselves.
    """

    def __init__(self, ctx, config: RelocConfig | None = None, relpose_config=None):
        self.ctx = ctx
        self.cfg = config or RelocConfig()
        self.relpose_config = relpose_config
        self.keyframes: list[Keyframe] = []
        self.reports: list[RelocReport] = []

    def add_keyframe(self, key: NodeKey, features: Features, image: np.ndarray | None = None) -> None:
        if len(features) >= 50:
            self.keyframes.append(Keyframe(key=key, features=features, image=image))

    def _est(self, key: NodeKey):
        e = self.ctx.estimate(key)
        return None if e is None else (np.asarray(e[0], float), np.asarray(e[1], float))

    def _relpose(self, fa: Features, fb: Features):
        try:
            _, rel = relpose_between(self.ctx.camera, fa, fb, config=self.relpose_config)
        except (VisnavError, ValueError) as e:  # the front end's errors, numpy's LinAlgError: no measurement
            log.debug("relocalisation relpose failed: %s", e)
            return None
        if not (rel.valid or rel.alternatives):
            return None
        return rel

    def _add(self, a: NodeKey, b: NodeKey, rel, bearing: bool) -> bool:
        try:
            self.ctx.add(relative_pose_measurement(a, b, rel, MeasurementSource.STOP_RELOC_KEYFRAME, bool(bearing)))
            return True
        except (VisnavError, ValueError) as e:  # MeasurementError, the bus's MessageError/BusError: dropped
            log.debug("relative pose %s->%s not added: %s", a, b, e)
            return False

    def relocalise(self, shots: list[tuple[NodeKey, Features]], images: list[np.ndarray] | None = None) -> RelocReport:
        """Add the stop's measurements; `shots` are (pose key at capture, features), in capture order;
        `images`: the shots' images (kept with the stop images that become keyframes)."""
        c = self.cfg
        pano = 0
        for (ka, fa), (kb, fb) in zip(shots, shots[1:]):
            ea, eb = self._est(ka), self._est(kb)
            if ea is None or eb is None:
                continue
            try:
                rot = rotation_between(self.ctx.camera, fa, fb)
            except (VisnavError, ValueError) as e:  # the front end's errors: no rotation, no measurement
                log.debug("panorama rotation failed: %s", e)
                rot = None
            if rot is None:
                continue
            dth, sig, _ = rot
            if abs(wrap_angle(dth - (eb[0][2] - ea[0][2]))) < math.radians(c.panorama_tol_deg):
                try:
                    self.ctx.add(rotation_measurement(ka, kb, dth, sig, MeasurementSource.STOP_RELOC_PANORAMA))
                    pano += 1
                except (VisnavError, ValueError) as e:  # MeasurementError, MessageError, BusError: dropped
                    log.debug("panorama link %s->%s not added: %s", ka, kb, e)
        cands = []
        kf_est = {}
        for key, f in shots:
            e = self._est(key)
            if e is None:
                continue
            p = e[0]
            scored = []
            for kf in self.keyframes:
                if kf.key == key:
                    continue
                if kf.key not in kf_est:
                    kf_est[kf.key] = self._est(kf.key)
                ek = kf_est[kf.key]
                if ek is None:
                    continue
                dh = abs(wrap_angle(ek[0][2] - p[2]))
                d = math.hypot(ek[0][0] - p[0], ek[0][1] - p[1])
                if dh < math.radians(c.max_heading_diff_deg) and d < c.max_dist_m:
                    scored.append((d + 2.0 * dh, kf))
            scored.sort(key=lambda t: t[0])
            # nearest first; the next one only when the nearer gave no usable answer
            for _, kf in scored[:c.keyframes_per_image]:
                rel = self._relpose(f, kf.features)
                if rel is None or int(getattr(rel, "num_inliers", 0)) < c.min_inliers:
                    continue
                if not (rel.valid or alternatives_agree(rel)):
                    continue
                rel = rel if rel.valid else rel.alternatives[0]  # agreeing plane solutions: either is the motion
                ek = kf_est[kf.key][0]
                off = wrap_angle(ek[2] - float(rel.dtheta_rad) - p[2])
                cands.append((key, kf.key, rel, off, e, ek))
                break
        pose_now = self._est(self.ctx.pose_key)
        sig_th = heading_sigma_rad(pose_now[1]) if pose_now is not None else math.radians(5.0)
        med, agree = heading_consensus([cd[3] for cd in cands], math.radians(c.consensus_tol_deg))
        n_kf = 0
        if len(cands) == 0:
            reason = "no keyframe answer"
        elif int(agree.sum()) < c.min_agree:
            reason = f"no consensus ({int(agree.sum())} of {len(cands)} agree)"
        elif abs(med) > 4.0 * sig_th + math.radians(3.0):
            reason = f"correction {math.degrees(med):.1f} deg implausible (sigma {math.degrees(sig_th):.1f} deg)"
        else:
            for (key, kfk, rel, _off, e, ek), ok in zip(cands, agree):
                if not ok:
                    continue
                p, cov = e
                d = math.hypot(ek[0] - p[0], ek[1] - p[1])
                # bearing_valid is False on a plane solution
                use_b = getattr(rel, "bearing_valid", False) and d >= c.min_bearing_baseline_m
                if use_b:
                    pred = wrap_angle(math.atan2(ek[1] - p[1], ek[0] - p[0]) - (p[2] + med))
                    gate = math.radians(c.bearing_gate_deg) + 3.0 * math.atan2(position_sigma_m(cov), d)
                    use_b = abs(wrap_angle(float(rel.bearing_rad) - pred)) < gate
                n_kf += self._add(key, kfk, rel, bearing=use_b)
            reason = "ok"
        # well-localised stop images serve the next stops
        for n, (key, f) in enumerate(shots):
            e = self._est(key)
            if e is not None and position_sigma_m(e[1]) < c.keyframe_sigma_m \
                    and heading_sigma_rad(e[1]) < math.radians(c.keyframe_sigma_deg):
                self.add_keyframe(key, f, images[n] if images is not None and n < len(images) else None)
        rep = RelocReport(panorama_links=pano, keyframe_links=n_kf, candidates=len(cands),
                          heading_correction_rad=med if n_kf else 0.0, reason=reason)
        self.reports.append(rep)
        log.info("stop relocalised: %d panorama links, %d/%d keyframe links, heading %+.2f deg (%s)", pano, n_kf,
                 len(cands), math.degrees(rep.heading_correction_rad), reason)
        return rep
