"""The thesis' mission, end to end (seed slides 9, 19-36), written once against `MissionContext`.

Stage 1 (slide 9): locate all the target poses.
- Anchor: the start pose X0 coincides with the reference node R, which the
  estimator holds at the origin: the reference frame IS the world frame of
  every estimate, map and graph here (slide 30).
- Room estimation (slides 23-25, `room_estimation.py`): 12 stereo pairs around
  the start; the reference image is the richest of the pairs' first images
  (taken at the start position), saved with the result.
- Coverage (slides 26-29, `coverage.py`): greedy stops of 12 images each,
  every not-yet-found target tried on every image. On a Yes: home onto the
  target (`frontend.homing`), add the target-reached `PoseCoincidence`
  (slide 33), return to the reference and home onto its image, add the
  back-at-reference coincidence (slides 30, 34). An excursion that finds
  nothing also ends at the reference after `max_stops_per_excursion` stops,
  or as soon as the pose covariance is too large (`lost_sigma_m`, slide 30).
- Drift between returns (`StopRelocaliser`): each stop's 12 images are tied
  to each other (pure rotations) and to keyframes of similar heading (the
  room-estimation images, well-localised stop images) by relative poses
  (slides 11-15) that agree on one heading correction, so a stop is where
  the coverage believes it is.
- Drives (`visual_odometry.py`, `MissionConfig.measured_drives`): every turn
  and leg between stops, targets and the reference is measured by vision and
  gated against odometry; a failed return to the reference relocalises on the
  reference or a found target (`scan_and_home`, slide 36).
Stage 2 (slide 35): for every pair of found targets drive from one to the
other and back, homing onto each target image; on failure return to the
reference and mark the edge N/A. The back end estimates each edge from both
ways; the result carries the `TargetGraph` (slide 39).
Application (slide 36): `navigate_to` from an unknown pose.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from factors.measurements import REFERENCE, NodeKey, NodeKind, PoseCoincidence, PosePrior, RelativePose, robot, target
from frontend.features import Features, extract
from frontend.target_match import MatchLevel, TargetMatcher
from service.mission.baselines import GreedyCoveragePlanner, LawnmowerPlanner, RandomWalkPlanner
from service.mission.coverage import ConfigGrid, CoverageState, StencilCache, StopPlan, apply_stop
from service.mission.room_estimation import (RoomEstimationConfig, RoomEstimationError, alternatives_agree,
                                              estimate_room)
from service.mission.roommap import RoomMap, dilate, path_length_m
from service.mission.sic import SingleImageCover, load_sic_or_default
from service.mission.visual_odometry import VisualOdometer, VisualOdometryConfig, rotation_between

log = logging.getLogger(__name__)

COINCIDENCE_MIN_VAR = (1e-6, 1e-6, 1e-7)


class MissionError(RuntimeError):
    """The mission cannot go on (with the stage and the reason)."""


@dataclass(frozen=True)
class RelocConfig:
    """Thresholds of the stop relocalisation (`StopRelocaliser`); measured on two_rooms (see `relocalise`)."""

    min_inliers: int = 40
    """a keyframe relative pose needs this many inliers (the target Yes level is 26; wrong poses seen up to ~14)."""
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
    min_sigma_dtheta_deg: float = 0.1
    min_sigma_bearing_deg: float = 0.5


@dataclass(frozen=True)
class Keyframe:
    """An image whose pose node the estimator holds: a room-estimation image or a well-localised stop image."""

    key: NodeKey
    features: Features = field(repr=False)


@dataclass(frozen=True)
class RelocReport:
    """What one stop's relocalisation added: panorama links, keyframe links, the heading correction (rad)."""

    panorama_links: int
    keyframe_links: int
    candidates: int
    heading_correction_rad: float
    reason: str


def _heading_sigma(cov) -> float:
    c = np.asarray(cov, float)
    return math.sqrt(max(float(c[2, 2]), 0.0))


def _position_sigma(cov) -> float:
    c = np.asarray(cov, float)[:2, :2]
    return math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (c + c.T)).max()), 0.0))


def heading_consensus(offsets_rad, tol_rad: float) -> tuple[float, np.ndarray]:
    """(median offset, mask of the offsets within tol of it); offsets are small wrapped angles."""
    o = np.asarray(offsets_rad, float)
    if o.size == 0:
        return math.nan, np.zeros(0, bool)
    med = float(np.median(o))
    return med, np.abs((o - med + math.pi) % (2 * math.pi) - math.pi) < tol_rad


class StopRelocaliser:
    """Bounds odometry drift during the search with relative poses between images (seed slides 11-15, 30).

    Every 30-degree rotation at a stop costs heading (2 % of the angle, slide
    32), so after a few stops the estimate can be a metre off and the coverage
    marks the wrong part of the configuration space as searched (two_rooms
    with the changes on, seed 0: stops 1.0-1.8 m off, target 6 never imaged
    where the coverage believed). After each stop:
    1. panorama: consecutive images at the stop are a pure rotation; their
       dtheta from vision (`rotation_between`, gated against odometry) makes
       the stop rigid;
    2. keyframes: every image is matched with the nearest keyframes of
       similar heading (room-estimation images, earlier well-localised stop
       images); each answer implies the stop's heading; only answers agreeing
       with their median (a consensus, so one confident wrong pose cannot
       pull the estimate) become `RelativePose` measurements, with the
       bearing when it is within a gate of the prediction.
    Stop images localised well enough become keyframes themselves.
    """

    def __init__(self, ctx, config: RelocConfig | None = None):
        self.ctx = ctx
        self.cfg = config or RelocConfig()
        self.keyframes: list[Keyframe] = []
        self.reports: list[RelocReport] = []

    def add_keyframe(self, key: NodeKey, features: Features) -> None:
        if len(features) >= 50:
            self.keyframes.append(Keyframe(key, features))

    def _est(self, key: NodeKey):
        e = self.ctx.estimate(key)
        return None if e is None else (np.asarray(e[0], float), np.asarray(e[1], float))

    def _relpose(self, fa: Features, fb: Features):
        from frontend.target_match import relpose_between

        try:
            _, rel = relpose_between(self.ctx.camera, fa, fb)
        except Exception as e:  # noqa: BLE001 - no relative pose is no measurement, never a crashed mission
            log.debug("relocalisation relpose failed: %s", e)
            return None
        if not (math.isfinite(getattr(rel, "dtheta_rad", math.nan))):
            return None
        return rel

    def _add(self, a: NodeKey, b: NodeKey, rel, bearing: bool) -> bool:
        c = self.cfg
        try:
            self.ctx.add(RelativePose.from_estimate(a, b, rel, bool(bearing), math.radians(c.min_sigma_bearing_deg),
                                                    math.radians(c.min_sigma_dtheta_deg)))
            return True
        except Exception as e:  # noqa: BLE001 - an unusable measurement is dropped
            log.debug("relative pose %s->%s not added: %s", a, b, e)
            return False

    def relocalise(self, shots: list[tuple[NodeKey, Features]]) -> RelocReport:
        """Add the stop's measurements; `shots` are (pose key at capture, features), in capture order."""
        c = self.cfg
        pano = 0
        for (ka, fa), (kb, fb) in zip(shots, shots[1:]):
            ea, eb = self._est(ka), self._est(kb)
            if ea is None or eb is None:
                continue
            try:
                rot = rotation_between(self.ctx.camera, fa, fb)
            except Exception as e:  # noqa: BLE001 - no rotation is no measurement
                log.debug("panorama rotation failed: %s", e)
                rot = None
            if rot is None:
                continue
            dth, sig, _ = rot
            if abs(_wrap(dth - (eb[0][2] - ea[0][2]))) < math.radians(c.panorama_tol_deg):
                try:
                    self.ctx.add(RelativePose(ka, kb, 0.0, dth, 1.0, max(sig, math.radians(c.min_sigma_dtheta_deg)),
                                              0.0, False))
                    pano += 1
                except Exception as e:  # noqa: BLE001 - an unusable measurement is dropped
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
                dh = abs(_wrap(ek[0][2] - p[2]))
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
                ek = kf_est[kf.key][0]
                off = _wrap(ek[2] - float(rel.dtheta_rad) - p[2])
                cands.append((key, kf.key, rel, off, e, ek))
                break
        pose_now = self._est(self.ctx.pose_key)
        sig_th = _heading_sigma(pose_now[1]) if pose_now is not None else math.radians(5.0)
        med, agree = heading_consensus([cd[3] for cd in cands], math.radians(c.consensus_tol_deg))
        n_kf = 0
        if len(cands) == 0:
            reason = "no keyframe answer"
        elif int(agree.sum()) < c.min_agree:
            reason = f"no consensus ({int(agree.sum())} of {len(cands)} agree)"
        elif abs(med) > 4.0 * sig_th + math.radians(3.0):
            reason = f"correction {math.degrees(med):.1f} deg implausible (sigma {math.degrees(sig_th):.1f} deg)"
        else:
            for (key, kfk, rel, off, e, ek), ok in zip(cands, agree):
                if not ok:
                    continue
                p, cov = e
                d = math.hypot(ek[0] - p[0], ek[1] - p[1])
                use_b = bool(getattr(rel, "bearing_valid", False)) and rel.valid and d >= c.min_bearing_baseline_m
                if use_b:
                    pred = _wrap(math.atan2(ek[1] - p[1], ek[0] - p[0]) - (p[2] + med))
                    gate = math.radians(c.bearing_gate_deg) + 3.0 * math.atan2(_position_sigma(cov), d)
                    use_b = abs(_wrap(float(rel.bearing_rad) - pred)) < gate
                n_kf += self._add(key, kfk, rel, bearing=use_b)
            reason = "ok"
        # well-localised stop images serve the next stops
        for key, f in shots:
            e = self._est(key)
            if e is not None and _position_sigma(e[1]) < c.keyframe_sigma_m \
                    and _heading_sigma(e[1]) < math.radians(c.keyframe_sigma_deg):
                self.add_keyframe(key, f)
        rep = RelocReport(pano, n_kf, len(cands), med if n_kf else 0.0, reason)
        self.reports.append(rep)
        log.info("stop relocalised: %d panorama links, %d/%d keyframe links, heading %+.2f deg (%s)", pano, n_kf,
                 len(cands), math.degrees(rep.heading_correction_rad), reason)
        return rep


@dataclass(frozen=True)
class MissionConfig:
    """Everything the mission decides with; defaults are the shipped behaviour.

    planner: "ours" (greedy SIC coverage), "lawnmower" or "random".
    home_on_targets: False runs the search only (detections, no homing, no graph): the coverage bench.
    """

    seed: int = 0
    planner: str = "ours"
    room: RoomEstimationConfig = field(default_factory=RoomEstimationConfig)
    homing: Any = None
    sic_path: str | None = None
    candidate_spacing_m: float = 0.5
    stop_cost_m: float = 1.5
    lawnmower_spacing_m: float = 1.0
    random_max_step_m: float = 1.5
    max_stops: int = 80
    max_stops_per_excursion: int = 5
    fallback_sic_scale: float = 0.6
    home_on_targets: bool = True
    build_graph: bool = True
    homing_retries: int = 2
    approach_m: float = 0.5
    """homing starts this far behind a known goal pose, facing it."""
    report_trajectory_nodes: int = 150
    max_scans: int = 2
    """extra room-estimation scans at exploration frontiers when the known space is covered."""
    frontier_radius_m: float = 1.5
    frontier_min_unknown_cells: int = 40
    explore_at_coverage: float = 1.1
    """ours explores a frontier once this fraction of the known configuration space is covered; > 1 = only
    when the known space is exhausted (measured better on two_rooms: median 60 vs 129 images at 0.8)."""
    sic_reach_m: float = 3.5
    """cap on the distance a SIC reaches from its image (the table was measured in rooms of a few metres)."""
    search_unknown: bool = True
    """ours: the coverage's search space includes the map's unknown reachable cells (space seen through a
    doorway but not scanned), so stops that look into it score for it (see `ConfigGrid.from_room`).
    With `use_room_images` the first stop is the doorway, from which room B's targets are seen:
    `python bench/coverage.py --worlds two_rooms --seeds 10 --quick` median 16 images (13-24), 2.4 m,
    every target found in every seed, also with the changes; with room images alone 69-89 images
    (seeds 0-3), neither 80-101. A target found so stands in unscanned space: `map_found_targets`.
    Alone (session 2) it went through the doorway after the first stop but then covered the rest of the
    unknown room, larger than the true one, before coming back for a target of room A the first stop
    missed (median 49 images vs 46 without)."""
    unmapped_target_radius_m: float = 0.3
    """a found target with unknown map cells this close is in unmapped space (`map_found_targets`)."""
    use_room_images: bool = True
    """try every target on the 12 first images of each room-estimation scan (taken at the scan position every
    30 degrees, slide 24) and count them as a stop there: the scan position is then not imaged again. Every
    planner of the coverage bench gets them (they are taken anyway); the lawnmower gains nothing from
    them on two_rooms (6.0 m sweep: 32-45 images in seeds 0-3 with them, 32-43 without)."""
    max_unreached_skips: int = 30
    """stops not reached (robot left where it already imaged) skipped without imaging, at most this many."""
    relocalise: bool = True
    """tie every stop's images to the keyframes (room-estimation images, well-localised stop images) with
    relative poses (slides 11-15), so odometry drift does not move the stops away from where the coverage
    believes they are (see `StopRelocaliser`)."""
    reloc: "RelocConfig" = None  # type: ignore[assignment]
    lost_sigma_m: float = 0.35
    """a position 1-sigma above this (or a heading one above `lost_sigma_deg`) ends the excursion: back to
    the reference before the next stop (slide 30: the covariance decides, not only the stop count)."""
    lost_sigma_deg: float = 8.0
    measured_drives: tuple[str, ...] = ("search", "graph", "nav")
    """phases whose drives have every turn and leg measured by vision (`VisualOdometer`; the images count):
    two_rooms' door is 1.2 m wide, odometry alone missed it after a long leg (see `visual_odometry.py`)."""
    visual_odometry: VisualOdometryConfig = field(default_factory=VisualOdometryConfig)
    recover_by_recognition: bool = True
    """a failed return to the reference turns around once to recognise the reference or a found target and
    homes onto it (slide 36's relocalisation), then tries the reference again (`return_to_reference`)."""

    def __post_init__(self) -> None:
        if self.reloc is None:
            object.__setattr__(self, "reloc", RelocConfig())
        if self.planner not in ("ours", "lawnmower", "random"):
            raise MissionError(f"planner must be 'ours', 'lawnmower' or 'random', got {self.planner!r}")


@dataclass(frozen=True)
class Detection:
    """A target recognised on an image of a stop."""

    target_id: int
    stop_index: int
    heading_rad: float
    score: float
    level: str
    images_so_far: int
    travel_so_far_m: float
    pose_est: tuple[float, float, float] = (math.nan,) * 3
    """robot pose estimate when the image was taken (reference frame)."""
    bearing_rad: float = math.nan
    """direction to the target's camera centre seen from the image (body frame), nan if unobservable."""
    dtheta_rad: float = math.nan


@dataclass(frozen=True)
class HomingEvent:
    kind: str  # "target" | "reference" | "graph"
    target_id: int | None
    success: bool
    reason: str
    images: int
    residual: tuple[float, float, float]


@dataclass(frozen=True)
class MissionResult:
    """What the mission did and found. Poses in the reference frame (x, y, theta)."""

    ok: bool
    reason: str
    targets_total: int
    targets_found: tuple[int, ...]
    images_taken: int
    travel_m: float
    search_images: int
    """images until the last target was detected (room estimation included)."""
    search_travel_m: float
    room: RoomMap | None
    reference_key: NodeKey
    reference_image: np.ndarray | None
    stops: tuple[StopPlan, ...]
    detections: tuple[Detection, ...]
    homings: tuple[HomingEvent, ...]
    coverage_xy_fraction: np.ndarray | None
    """(nx, ny) fraction of headings covered Yes per cell, for the report."""
    coverage_fraction: float
    graph: Any = None
    connected_pairs: tuple[tuple[int, int], ...] = ()
    failed_pairs: tuple[tuple[int, int], ...] = ()
    target_estimates: dict = field(default_factory=dict)
    room_images: int = 0
    trajectory_est: np.ndarray | None = None
    """(K, 3) estimated robot poses of (a subsample of) the nodes X(k), for the report."""
    wall_s: float = 0.0


# ============================================================ context helpers
class _Counter:
    """A Driver proxy over the context that counts images and metres (what homing drives)."""

    def __init__(self, ctx):
        self.ctx = ctx
        self.images = 0
        self.travel_m = 0.0

    def capture(self) -> np.ndarray:
        self.images += 1
        return self.ctx.capture()

    def move(self, beta_rad: float, dist_m: float):
        rep = self.ctx.move(beta_rad, dist_m)
        self.travel_m += abs(rep.dist_m)
        return rep


def known_matcher(known: dict[int, tuple[NodeKey, Features]], camera) -> TargetMatcher:
    """The `TargetMatcher` of `_Mission.scan_and_home` over known poses' images (id -> (node, features))."""
    return TargetMatcher({i: f for i, (_, f) in known.items()}, camera)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _pose_est(ctx) -> np.ndarray:
    est = ctx.estimate(ctx.pose_key)
    if est is None:
        raise MissionError(f"no estimate for the robot pose {ctx.pose_key}: is the reference anchored?")
    return np.asarray(est[0], float)


def _pd_cov(cov) -> np.ndarray:
    c = np.asarray(cov, float).reshape(3, 3)
    if not np.all(np.isfinite(c)):
        c = np.diag([1e-4, 1e-4, 1e-5])
    c = 0.5 * (c + c.T) + np.diag(COINCIDENCE_MIN_VAR)
    w, v = np.linalg.eigh(c)
    return (v * np.maximum(w, 1e-9)) @ v.T


def _home(drv: _Counter, ctx, features: Features, config):
    from frontend.homing import home

    return home(drv, ctx.camera, features, config)


class _Mission:
    def __init__(self, ctx, config: MissionConfig):
        self.ctx = ctx
        self.cfg = config
        self.drv = _Counter(ctx)
        self.rng = np.random.default_rng(config.seed)
        self.room: RoomMap | None = None
        self.ref_key: NodeKey = REFERENCE
        self.ref_features: Features | None = None
        self.ref_image: np.ndarray | None = None
        self.target_features = {int(k): extract(v) for k, v in ctx.target_images.items()}
        self.matcher = TargetMatcher(self.target_features, ctx.camera)
        self.homings: list[HomingEvent] = []
        self.detections: list[Detection] = []
        self.stops: list[StopPlan] = []
        self.scans: list = []
        self.scan_origins: list = []
        self.scans_done = 0
        self.pending_room_pairs: list = []
        """stereo pairs of room-estimation scans not yet tried on the targets (`use_room_images`)."""
        self.reloc = StopRelocaliser(ctx, config.reloc)
        self.vo: VisualOdometer | None = None
        """set: drives go through it (turns and legs measured by vision), else plain odometry."""

    def measure_drives(self, phase: str) -> None:
        """From now on the turns and legs of `drive_to` / `turn_to` are measured by vision when `phase` is
        one of `measured_drives`, else plain odometry."""
        if phase not in self.cfg.measured_drives:
            self.vo = None
        elif self.vo is None:
            self.vo = VisualOdometer(self.ctx, self.drv, self.cfg.visual_odometry)

    def _move(self, beta_rad: float, dist_m: float):
        return (self.vo or self.drv).move(beta_rad, dist_m)

    # ------------------------------------------------------------ motion
    def turn_to(self, heading_rad: float, measured: bool = True) -> None:
        """Turn in place to a heading (estimated frame); `measured=False`: plain odometry (a stop's own
        images measure its turns, `StopRelocaliser`)."""
        th = _pose_est(self.ctx)[2]
        b = _wrap(heading_rad - th)
        if abs(b) > 1e-4:
            (self._move if measured else self.drv.move)(b, 0.0)

    def drive_to(self, goal_xy: tuple[float, float], heading_rad: float | None = None, tol_m: float = 0.15) -> bool:
        """Follow a planned path over the room map's free space to goal (estimated frame)."""
        room = self.room
        for attempt in range(4):
            p = _pose_est(self.ctx)
            if math.hypot(goal_xy[0] - p[0], goal_xy[1] - p[1]) < tol_m:
                break
            path = room.plan_path((p[0], p[1]), goal_xy) if room is not None else [(p[0], p[1]), goal_xy]
            if path is None:
                log.info("no path from (%.2f, %.2f) to (%.2f, %.2f)", p[0], p[1], *goal_xy)
                return False
            blocked = False
            for wp in path[1:]:
                p = _pose_est(self.ctx)
                d = math.hypot(wp[0] - p[0], wp[1] - p[1])
                if d < 1e-3:
                    continue
                beta = _wrap(math.atan2(wp[1] - p[1], wp[0] - p[0]) - p[2])
                rep = self._move(beta, d)
                if rep.blocked:
                    self._mark_blocked(wp)
                    blocked = True
                    break
            if not blocked:
                break
        if heading_rad is not None:
            self.turn_to(heading_rad)
        return True

    def approach(self, goal: np.ndarray) -> None:
        """Stand `approach_m` behind a pose, facing its heading, so homing sees the goal ahead (slide 17)."""
        back = self.cfg.approach_m
        for d in (back, 0.6 * back, 0.0):
            x, y = goal[0] - d * math.cos(goal[2]), goal[1] - d * math.sin(goal[2])
            if self.room is None or self.room.is_free(x, y) or d == 0.0:
                self.drive_to((x, y), float(goal[2]), tol_m=0.08)
                return

    def _mark_blocked(self, wp) -> None:
        """An obstacle the stereo pairs did not see: close the cells ahead of the robot in the map."""
        if self.room is None:
            return
        e = self.ctx.estimate(self.ctx.pose_key)
        if e is not None and _position_sigma(e[1]) > self.cfg.lost_sigma_m:
            # the robot does not know well where it is: closing cells there would damage the map
            log.info("blocked with a position sigma of %.2f m: map left as it is", _position_sigma(e[1]))
            return
        p = _pose_est(self.ctx)
        th = math.atan2(wp[1] - p[1], wp[0] - p[0])
        # `RoomMap.mark_blocked` never splits the free space: a bumped door post narrows the door, it
        # does not shut it (the old 0.45 m disc did, and every later plan through the door failed)
        closed = self.room.mark_blocked(p[0], p[1], th, self.cfg.room.robot_radius_m)
        log.info("blocked near (%.2f, %.2f): %d map cells closed", p[0], p[1], closed)

    # ----------------------------------------------------------- homing
    def home_onto(self, kind: str, tid: int | None, features: Features, node: NodeKey) -> bool:
        before = self.drv.images
        try:
            res = _home(self.drv, self.ctx, features, self.cfg.homing)
        except Exception as e:  # a homing crash is an unsuccessful homing, never a crashed mission
            log.warning("homing onto %s raised %s: %s", node, type(e).__name__, e)
            self.homings.append(HomingEvent(kind, tid, False, f"{type(e).__name__}: {e}", self.drv.images - before,
                                            (math.nan,) * 3))
            return False
        self.homings.append(HomingEvent(kind, tid, bool(res.success), str(res.reason), self.drv.images - before,
                                        tuple(float(v) for v in res.residual)))
        if not res.success:
            log.info("homing onto %s failed: %s", node, res.reason)
            return False
        dx, dy, dth = (float(v) for v in res.residual)
        self.ctx.add(PoseCoincidence(self.ctx.pose_key, node, dx, dy, dth, _pd_cov(res.residual_cov)))
        return True

    def lost(self) -> bool:
        """The pose estimate is too uncertain to place the next stop (slide 30: the covariance decides)."""
        e = self.ctx.estimate(self.ctx.pose_key)
        if e is None:
            return True
        return (_position_sigma(e[1]) > self.cfg.lost_sigma_m
                or _heading_sigma(e[1]) > math.radians(self.cfg.lost_sigma_deg))

    def scan_and_home(self, known: dict[int, tuple[NodeKey, Features]], matcher: TargetMatcher,
                      kind: str) -> int | None:
        """Slide 36's relocalisation: a full turn of 12 images; home onto the best-recognised known pose.

        `known`: id -> (node, image features) of poses the estimator holds (targets, the reference);
        `matcher`: a `TargetMatcher` over the same ids and features (`known_matcher`; built once per
        navigation, its search trees are not rebuilt for every scan).
        Homing works best onto an image seen nearly straight ahead, so the Yes views are ranked by
        |bearing|, then score; only the best is tried (homing moves the robot, the other views are
        stale then). Returns the id homed onto, or None.
        """
        seen = []
        for k in range(12):
            f = extract(self.drv.capture())
            for r in matcher.match(f):
                if r.level is MatchLevel.YES:
                    rp = r.relpose
                    b = float(getattr(rp, "bearing_rad", 0.0)) if rp is not None else 0.0
                    bv = bool(getattr(rp, "bearing_valid", False)) if rp is not None else False
                    seen.append((abs(b) if bv and math.isfinite(b) else 0.5, -r.score, k, r.target_id))
            self.drv.move(math.radians(30.0), 0.0)
        # the robot faces heading 12 * 30 deg = its start heading again
        if not seen:
            return None
        _, _, k, cand = min(seen)
        self.drv.move(_wrap(math.radians(30.0 * k)), 0.0)
        node, feats = known[cand]
        tid = node.index if node.kind is NodeKind.TARGET else None
        return cand if self.home_onto(kind, tid, feats, node) else None

    def return_to_reference(self) -> bool:
        """Approach the reference and home onto its image (slide 30); when that fails, relocalise on any
        known pose (`scan_and_home`: the reference or a found target) and try once more from there."""
        self.ctx.progress("return-to-reference")
        for attempt in range(2):
            est = self.ctx.estimate(self.ref_key)
            ref = np.asarray(est[0], float) if est else np.zeros(3)
            for _ in range(self.cfg.homing_retries):
                self.approach(ref)
                if self.home_onto("reference", None, self.ref_features, self.ref_key):
                    return True
            if attempt == 0 and self.cfg.recover_by_recognition:
                known = {-1: (self.ref_key, self.ref_features)}
                known.update({t: (target(t), f) for t, f in self.target_features.items()
                              if self.ctx.estimate(target(t)) is not None})
                self.ctx.progress("recover")
                got = self.scan_and_home(known, known_matcher(known, self.ctx.camera), "recover")
                log.info("reference not reached: relocalised on %s", "nothing" if got is None else
                         ("the reference" if got == -1 else f"target {got}"))
                if got == -1:
                    return True
                if got is None:
                    return False
        return False

    def go_to_target(self, tid: int) -> bool:
        est = self.ctx.estimate(target(tid))
        if est is None:
            return False
        t = np.asarray(est[0], float)
        for _ in range(self.cfg.homing_retries):
            self.approach(t)
            if self.home_onto("graph", tid, self.target_features[tid], target(tid)):
                return True
        return False

    # ------------------------------------------------------------ stages
    def anchor(self) -> None:
        if self.ctx.estimate(REFERENCE) is None:
            self.ctx.add(PosePrior(REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-6, 1e-6, 1e-8])))
        self.ctx.add(PoseCoincidence(self.ctx.pose_key, REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-8, 1e-8, 1e-10])))

    def estimate_room(self):
        est = estimate_room(_CtxView(self.ctx, self.drv), self.cfg.room)
        return self.adopt_room(est)

    def adopt_room(self, est):
        """Take a room estimate made on this context: map, scan, keyframes and the reference image."""
        self.room = est.room
        self.pending_room_pairs.append((est.origin_xy, est.pairs))
        self.scans.append((est.origin_xy, est.points_w))
        self.scan_origins.append(est.origin_xy)
        # reference image: the pair-0 image (X0 = R) unless another start-position image is much richer
        best = max(est.pairs, key=lambda p: p.num_features_a)
        first = est.pairs[0]
        pick = first if first.num_features_a >= 0.7 * best.num_features_a else best
        self.ref_key = REFERENCE if pick is first else pick.key_a
        self.ref_features = pick.features_a
        self.ref_image = pick.image_a
        for pr in est.pairs:
            self.reloc.add_keyframe(pr.key_a, pr.features_a)
        log.info("room: %d walls, %d obstacle points, %d free cells; reference %s (%d features)",
                 est.room.walls.shape[0], est.room.obstacle_points.shape[0], int(est.room.free.sum()),
                 self.ref_key, pick.num_features_a)
        return est

    def home_via_ray(self, tid: int) -> bool:
        """Homing from the detecting view failed: the target lies along the view's bearing (slides 11, 15).

        Stand on that ray (half, then a quarter, then three quarters of its
        free length), face the target's heading (the view's heading plus the
        measured dtheta), and home again from there.
        """
        det = next((d for d in reversed(self.detections) if d.target_id == tid), None)
        if det is None or self.room is None or not (math.isfinite(det.bearing_rad) and math.isfinite(det.dtheta_rad)):
            return False
        x, y, th = det.pose_est
        phi, psi = th + det.bearing_rad, _wrap(th + det.dtheta_rad)
        free_len = self.room.ray_distance(x, y, phi) - self.cfg.room.robot_radius_m
        for frac in (0.5, 0.25, 0.75):
            s = frac * free_len
            px, py = x + s * math.cos(phi), y + s * math.sin(phi)
            if s < 0.3 or not self.room.is_free(px, py):
                continue
            self.ctx.progress("target-approach", target_id=tid, x_m=round(px, 2), y_m=round(py, 2))
            self.drive_to((px, py), psi, tol_m=0.1)
            if self.home_onto("target", tid, self.target_features[tid], target(tid)):
                return True
        return False

    def explore(self) -> bool:
        """Coverage of the known free space is exhausted: scan again (12 stereo pairs) at the best frontier.

        A frontier is a free cell next to unknown space (outside every scan's
        star bound, e.g. through a doorway); the one with most unknown cells
        within `frontier_radius_m` wins. Returns False when there is none. A
        scan that cannot be mapped (too little evidence around it, e.g. in a
        corner) is no map update: the next frontier is tried while scans remain.
        """
        while self.scans_done < self.cfg.max_scans:
            try:
                return self._explore_once()
            except RoomEstimationError as e:
                log.info("frontier scan gave no map (%s): trying the next frontier", e)
        return False

    def _explore_once(self) -> bool:
        room = self.room
        if room is None or room.unknown is None:
            return False
        self.scans_done += 1
        r = max(1, int(round(self.cfg.frontier_radius_m / room.resolution_m)))
        unk = room.unknown.astype(np.int32)
        # unknown cells within r of every cell (box sum via cumulative sums)
        c = np.pad(np.cumsum(np.cumsum(unk, 0), 1), ((1, 0), (1, 0)))
        nx, ny = unk.shape
        i0 = np.clip(np.arange(nx) - r, 0, nx)
        i1 = np.clip(np.arange(nx) + r + 1, 0, nx)
        j0 = np.clip(np.arange(ny) - r, 0, ny)
        j1 = np.clip(np.arange(ny) + r + 1, 0, ny)
        box = c[i1][:, j1] - c[i0][:, j1] - c[i1][:, j0] + c[i0][:, j0]
        p = _pose_est(self.ctx)
        reach = room.geodesic_from(p[0], p[1])
        # a frontier touches unknown space directly (a free cell near a wall touches the wall's evidence first)
        frontier = room.free & dilate(room.unknown, int(math.ceil(self.cfg.room.robot_radius_m / room.resolution_m)) + 2)
        score = np.where(frontier & np.isfinite(reach), box, 0).astype(float)
        for ox, oy in self.scan_origins:  # not where we already scanned
            oi, oj = room.cell_of(ox, oy)
            ii, jj = np.ogrid[:nx, :ny]
            score[(ii - oi) ** 2 + (jj - oj) ** 2 < (1.0 / room.resolution_m) ** 2] = 0
        if score.max() < self.cfg.frontier_min_unknown_cells:
            log.info("no exploration frontier left")
            return False
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        goal = room.centre_of(int(i), int(j))
        self.ctx.progress("explore", x_m=round(goal[0], 2), y_m=round(goal[1], 2), scan=self.scans_done + 1)
        log.info("exploring frontier at (%.2f, %.2f): %d unknown cells nearby", goal[0], goal[1], int(score[i, j]))
        if not self.drive_to(goal):
            return False
        p = _pose_est(self.ctx)
        self.scan_origins.append((float(p[0]), float(p[1])))  # never this frontier again, mapped or not
        est = estimate_room(_CtxView(self.ctx, self.drv), self.cfg.room, previous_scans=self.scans)
        self.scan_origins[-1] = est.origin_xy
        self.pending_room_pairs.append((est.origin_xy, est.pairs))
        self.scans.append((est.origin_xy, est.points_w))
        self.room = est.room
        for pr in est.pairs:
            self.reloc.add_keyframe(pr.key_a, pr.features_a)
        return True

    def planner(self, sic: SingleImageCover):
        c = self.cfg
        if c.planner == "ours":
            return GreedyCoveragePlanner(StencilCache(sic, self.room.resolution_m, max_radius_m=self.cfg.sic_reach_m), self.rng,
                                         c.candidate_spacing_m, c.stop_cost_m, search_unknown=c.search_unknown)
        if c.planner == "lawnmower":
            return LawnmowerPlanner(c.lawnmower_spacing_m)
        return RandomWalkPlanner(self.rng, c.random_max_step_m, c.max_stops)

    def search(self, sic: SingleImageCover):
        """Stops until every target is found (or the planner and its fallback give up)."""
        ctx, cfg = self.ctx, self.cfg
        room = self.room
        grid = ConfigGrid.from_room(room, cfg.search_unknown)
        state = CoverageState.empty(grid)
        cache = StencilCache(sic, room.resolution_m, max_radius_m=cfg.sic_reach_m)
        planner = self.planner(sic)
        not_found = set(self.target_features)
        found: list[int] = []
        last_find = (self.drv.images, self.drv.travel_m)
        since_ref = 0
        fallback = 0
        self.measure_drives("search")
        skips = 0
        while not_found and len(self.stops) < cfg.max_stops:
            if self.pending_room_pairs:
                origin, pairs = self.pending_room_pairs.pop(0)
                if not cfg.use_room_images or not pairs:
                    continue
                done, hit = self.room_stop(origin, pairs, not_found, room)
                apply_stop(state, cache, done)
                for tid, heading in hit:
                    if cfg.home_on_targets:
                        self.turn_to(heading)  # face the target as the scan image did, then home (slide 17)
                        ok = (self.home_onto("target", tid, self.target_features[tid], target(tid))
                              or self.home_via_ray(tid))
                        self.return_to_reference()
                        if not ok:
                            continue
                    not_found.discard(tid)
                    found.append(tid)
                    last_find = (self.drv.images, self.drv.travel_m)
                    ctx.progress("target-found", target_id=tid, targets_found=len(found),
                                 targets_total=len(self.target_features), images_taken=self.drv.images)
                continue
            if since_ref > 0 and self.lost():
                self.return_to_reference()
                since_ref = 0
            p = _pose_est(ctx)
            # ours: most of the known space covered and targets still missing -> look beyond it first
            early = (cfg.planner == "ours" and self.scans_done < cfg.max_scans
                     and state.covered_fraction() >= cfg.explore_at_coverage)
            plan = None if early else planner.next_stop((p[0], p[1]), room, state)
            if plan is None and since_ref > 0:
                # before a new scan or a fallback pass: back where the pose is known, then plan again
                self.return_to_reference()
                since_ref = 0
                continue
            if plan is None and self.scans_done < cfg.max_scans and self.explore():
                # a new scan grew the map: rebuild the grid, replay the coverage so far, go on
                room = self.room
                grid = ConfigGrid.from_room(room, cfg.search_unknown)
                state = CoverageState.empty(grid)
                cache = StencilCache(sic, room.resolution_m, max_radius_m=cfg.sic_reach_m)
                for st in self.stops:
                    apply_stop(state, cache, st)
                planner = self.planner(sic)
                continue
            if plan is None:
                if fallback >= 2 or cfg.planner != "ours":
                    log.info("planner %s has no stop left; %d targets not found", planner.name, len(not_found))
                    break
                # the SIC was optimistic here: re-cover with a smaller one (same shape, scaled)
                fallback += 1
                small = _scaled_sic(sic, cfg.fallback_sic_scale ** fallback)
                state = CoverageState.empty(grid)
                state.visited_xy.extend((st.x_m, st.y_m) for st in self.stops)
                planner = GreedyCoveragePlanner(StencilCache(small, room.resolution_m, max_radius_m=cfg.sic_reach_m), self.rng,
                                                cfg.candidate_spacing_m, cfg.stop_cost_m,
                                                search_unknown=cfg.search_unknown)
                cache = StencilCache(small, room.resolution_m, max_radius_m=cfg.sic_reach_m)
                log.info("coverage exhausted with %d targets missing: fallback pass %d", len(not_found), fallback)
                continue
            if not self.drive_to((plan.x_m, plan.y_m)):
                room.free[room.cell_of(plan.x_m, plan.y_m)] = False
                continue
            p = _pose_est(ctx)
            if (skips < cfg.max_unreached_skips and math.hypot(p[0] - plan.x_m, p[1] - plan.y_m) > 0.5
                    and any(math.hypot(p[0] - st.x_m, p[1] - st.y_m) < 0.3 for st in self.stops)):
                # the stop was not reached and the robot stands where it already imaged: 12 images would add
                # nothing; the unreached position is dropped from the map instead
                skips += 1
                room.free[room.cell_of(plan.x_m, plan.y_m)] = False
                continue
            plan = replace(plan, x_m=float(p[0]), y_m=float(p[1]))
            self.stops.append(plan)
            since_ref += 1
            hit, taken = self.run_stop(plan, not_found, len(self.stops) - 1)
            # only the images actually taken cover anything (a find interrupts the stop)
            done = replace(plan, headings_rad=plan.headings_rad[:taken], dists_m=plan.dists_m[:taken])
            self.stops[-1] = done
            apply_stop(state, cache, done)
            ctx.progress("coverage", stop=len(self.stops), targets_found=len(found), targets_total=len(self.target_features),
                         images_taken=self.drv.images, covered=round(state.covered_fraction(), 3))
            for tid in hit:
                if cfg.home_on_targets:
                    if not (self.home_onto("target", tid, self.target_features[tid], target(tid))
                            or self.home_via_ray(tid)):
                        continue  # seen but not reached: keep searching for it
                not_found.discard(tid)
                found.append(tid)
                last_find = (self.drv.images, self.drv.travel_m)
                ctx.progress("target-found", target_id=tid, targets_found=len(found),
                             targets_total=len(self.target_features), images_taken=self.drv.images)
            # back to the reference after a find, or after a long excursion (drift, slide 30), whatever the planner
            if not_found and ((cfg.home_on_targets and hit) or since_ref >= cfg.max_stops_per_excursion):
                self.return_to_reference()
                since_ref = 0
        return found, state, last_find

    def room_stop(self, origin_xy, pairs, not_found: set[int], room: RoomMap):
        """The scan's 12 first images (slide 24) tried on every missing target, as a stop at the scan position.

        No image is taken: they were taken (and counted) by room estimation.
        Returns the stop (for the coverage) and [(target id, heading of the
        image that saw it)], one per target (its best-scoring view).
        """
        best: dict[int, tuple[float, float]] = {}
        stop_index = len(self.stops)
        for pr in pairs:
            # the pair's first image: at the scan position, heading as estimated at the end of the scan
            pose = np.array([origin_xy[0], origin_xy[1], pr.heading_rad])
            for tid in sorted(not_found):
                m = self.matcher.score_one(pr.features_a, tid)
                if m.level is not MatchLevel.YES:
                    continue
                rp = m.relpose
                bv = rp is not None and bool(getattr(rp, "bearing_valid", False))
                det = Detection(tid, stop_index, float(pose[2]), float(m.score), m.level.name, self.drv.images,
                                self.drv.travel_m, tuple(float(v) for v in pose),
                                float(rp.bearing_rad) if bv else math.nan,
                                float(rp.dtheta_rad) if rp is not None and math.isfinite(rp.dtheta_rad) else math.nan)
                if tid not in best or m.score > best[tid][0]:
                    best[tid] = (float(m.score), float(pose[2]))
                    # home_via_ray uses the latest detection of a target: keep the best view last
                    self.detections = [d for d in self.detections if not (d.target_id == tid
                                                                          and d.stop_index == stop_index)]
                    self.detections.append(det)
        heads = tuple(float(pr.heading_rad) for pr in pairs)
        plan = StopPlan(float(origin_xy[0]), float(origin_xy[1]), heads,
                        tuple(room.ray_distance(origin_xy[0], origin_xy[1], h) for h in heads))
        self.stops.append(plan)
        log.info("room-estimation images at (%.2f, %.2f) recognise targets %s", origin_xy[0], origin_xy[1],
                 sorted(best))
        return plan, [(tid, best[tid][1]) for tid in sorted(best)]

    def run_stop(self, plan: StopPlan, not_found: set[int], stop_index: int) -> tuple[list[int], int]:
        """12 images at the stop -> (targets recognised Yes, images taken); homing stops the stop at the first."""
        hits: list[int] = []
        shots: list[tuple[NodeKey, Features]] = []
        n_taken = len(plan.headings_rad)
        for n, h in enumerate(plan.headings_rad):
            self.turn_to(h, measured=False)
            f = extract(self.drv.capture())
            shots.append((self.ctx.pose_key, f))
            for tid in sorted(not_found - set(hits)):
                m = self.matcher.score_one(f, tid)
                if m.level is MatchLevel.YES:
                    hits.append(tid)
                    rp = m.relpose
                    bv = rp is not None and bool(getattr(rp, "bearing_valid", False))
                    self.detections.append(Detection(
                        tid, stop_index, h, float(m.score), m.level.name, self.drv.images, self.drv.travel_m,
                        tuple(float(v) for v in _pose_est(self.ctx)),
                        float(rp.bearing_rad) if bv else math.nan,
                        float(rp.dtheta_rad) if rp is not None and math.isfinite(rp.dtheta_rad) else math.nan))
            if hits and self.cfg.home_on_targets:
                hits, n_taken = hits[:1], n + 1
                break
            if not (not_found - set(hits)):
                n_taken = n + 1  # nothing left to find: the rest of the stop would image nothing new
                break
        if self.cfg.relocalise:
            self.reloc.relocalise(shots)
        return hits, n_taken

    def unmapped_targets(self, found: list[int]) -> list[int]:
        """Found targets standing in the map's unknown space (seen through a doorway, homed onto, never scanned)."""
        room = self.room
        if room is None or room.unknown is None:
            return []
        r = max(1, int(round(self.cfg.unmapped_target_radius_m / room.resolution_m)))
        out = []
        for tid in found:
            e = self.ctx.estimate(target(tid))
            if e is None:
                continue
            i, j = room.cell_of(float(e[0][0]), float(e[0][1]))
            win = room.unknown[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1]
            if win.size and bool(win.any()):
                out.append(tid)
        return out

    def map_found_targets(self, found: list[int]) -> None:
        """Scan a frontier (12 stereo pairs, slides 23-25) while a found target stands in unknown space.

        Graph building and navigation plan their drives in the map; a target found from a doorway stop
        (`search_unknown`) lies in a room no scan has mapped, and drives to it were planned through
        nothing (two_rooms seed 1 without this: every edge to target 5 failed, 10/15, navigation 7/10).
        The frontier is the search's (`explore`: most unknown space nearby): scanning the one nearest to
        the targets instead, two_rooms seed 2 scanned 3 m inside room B and the drives through the
        doorway kept bumping its post (11/15 edges, navigation 7/10; the search's choice 15/15, 10/10).
        """
        scanned = False
        while self.scans_done < self.cfg.max_scans:
            out = self.unmapped_targets(found)
            if not out:
                break
            log.info("targets %s stand in unmapped space: scanning a frontier", out)
            if not self.explore():
                break
            scanned = True
        if scanned:
            self.return_to_reference()  # the pose is known there (slide 30) before the graph drives start

    def build_graph(self, found: list[int]):
        """Slide 35: every pair forth and back; failure -> back to the reference, edge N/A."""
        ids = sorted(found)
        connected, failed = set(), set()
        for a, i in enumerate(ids):
            for j in ids[a + 1:]:
                self.ctx.progress("graph", edge=f"{i}-{j}", edges_done=len(connected) + len(failed))
                ok = self.go_to_target(i) and self.go_to_target(j) and self.go_to_target(i)
                if ok:
                    connected.add((i, j))
                else:
                    failed.add((i, j))
                    self.return_to_reference()
        self.return_to_reference()
        return connected, failed


class _CtxView:
    """The context with motion and capture routed through the counter (room estimation uses it)."""

    def __init__(self, ctx, drv: _Counter):
        self._ctx, self._drv = ctx, drv

    def __getattr__(self, name):
        return getattr(self._ctx, name)

    def capture(self):
        return self._drv.capture()

    def move(self, beta_rad, dist_m):
        return self._drv.move(beta_rad, dist_m)


def _scaled_sic(sic: SingleImageCover, s: float) -> SingleImageCover:
    return replace(sic, u_axis=sic.u_axis * s, v_axis=sic.v_axis * s)


def not_all_returned(m: "_Mission") -> bool:
    """True when the last homing was not onto the reference (the robot is away from it)."""
    return bool(m.homings) and m.homings[-1].kind != "reference"


def graph_from_estimates(ctx, ids, connected, failed):
    """TargetGraph from the context: the back end's joint estimate when offered, else marginals."""
    from factors.graph import TargetEdge, TargetGraph, TargetNode

    fn = getattr(ctx, "target_graph", None)
    if fn is not None:
        try:
            return fn(set(connected), set(failed))
        except Exception as e:
            log.warning("context target_graph failed (%s); composing marginals", e)
    nodes, edges = [], []
    est = {i: ctx.estimate(target(i)) for i in ids}
    for i in ids:
        if est[i] is not None:
            p, c = est[i]
            nodes.append(TargetNode(int(i), float(p[0]), float(p[1]), float(p[2]), tuple(map(tuple, np.asarray(c)))))
    for a, i in enumerate(ids):
        for j in ids[a + 1:]:
            if (i, j) in failed or est[i] is None or est[j] is None:
                edges.append(TargetEdge.failed(i, j))
            elif (i, j) in connected:
                pi, ci = est[i]
                pj, cj = est[j]
                c, s = math.cos(pi[2]), math.sin(pi[2])
                R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
                d = R @ (np.asarray(pj) - np.asarray(pi))
                d[2] = _wrap(d[2])
                edges.append(TargetEdge.from_pose_cov(i, j, d, R @ (np.asarray(ci) + np.asarray(cj)) @ R.T))
    return TargetGraph(nodes=tuple(nodes), edges=tuple(edges))


# ================================================================ entry points
def run_mission(ctx, config: MissionConfig | None = None) -> MissionResult:
    """The whole of stage 1 and stage 2 on `ctx` (see the module docstring)."""
    cfg = config or MissionConfig()
    t0 = time.perf_counter()
    m = _Mission(ctx, cfg)
    total = len(m.target_features)
    if total == 0:
        raise MissionError("the mission needs at least one target image")
    ctx.progress("start", targets_total=total)
    m.anchor()
    ctx.progress("room-estimation")
    room_est = m.estimate_room()
    room_images = m.drv.images
    sic = load_sic_or_default(cfg.sic_path)
    found, state, (search_images, search_travel) = m.search(sic)
    if len(found) < total:
        search_images, search_travel = m.drv.images, m.drv.travel_m
    connected, failed, graph = set(), set(), None
    if cfg.home_on_targets and len(found) >= 1:
        m.measure_drives("graph")
        m.map_found_targets(found)
        if cfg.build_graph and len(found) >= 2:
            connected, failed = m.build_graph(found)
        elif not_all_returned(m):
            m.return_to_reference()
        # without graph building the graph still carries the target nodes (navigation then drives on them)
        graph = graph_from_estimates(ctx, sorted(found), connected, failed)
    tgt_est = {}
    for tid in found:
        e = ctx.estimate(target(tid))
        if e is not None:
            tgt_est[tid] = (np.asarray(e[0], float), np.asarray(e[1], float))
    last = ctx.pose_key.index
    ks = np.unique(np.linspace(0, last, min(last + 1, cfg.report_trajectory_nodes)).astype(int))
    traj = []
    for k in ks:
        e = ctx.estimate(robot(int(k)))
        if e is not None:
            traj.append(np.asarray(e[0], float))
    free3 = state.grid.free
    cov_xy = np.where(free3, state.yes.mean(axis=2), np.nan)
    ok = len(found) == total
    ctx.progress("done", targets_found=len(found), targets_total=total, images_taken=m.drv.images)
    return MissionResult(
        ok=ok, reason="all targets found" if ok else f"{total - len(found)} of {total} targets not found",
        targets_total=total, targets_found=tuple(found), images_taken=m.drv.images, travel_m=m.drv.travel_m,
        search_images=search_images, search_travel_m=search_travel, room=m.room, reference_key=m.ref_key,
        reference_image=m.ref_image, stops=tuple(m.stops), detections=tuple(m.detections),
        homings=tuple(m.homings), coverage_xy_fraction=cov_xy, coverage_fraction=state.covered_fraction(),
        graph=graph, connected_pairs=tuple(sorted(connected)), failed_pairs=tuple(sorted(failed)),
        target_estimates=tgt_est, room_images=room_images, trajectory_est=np.asarray(traj) if traj else None,
        wall_s=time.perf_counter() - t0)


@dataclass(frozen=True)
class NavResult:
    """Navigation from an unknown pose (slide 36)."""

    success: bool
    reason: str
    goal_id: int
    start_id: int | None
    path: tuple[int, ...]
    final_pose: tuple[float, float, float] | None
    final_cov: np.ndarray | None
    images: int
    travel_m: float
    random_moves: int


def navigate_to(ctx, graph, target_id: int, room: RoomMap | None = None, homing_config: Any = None,
                max_random_moves: int = 8, seed: int = 0) -> NavResult:
    """Slide 36: rotate until a graph target is recognised (else a random move and retry), home onto it,
    then follow the lowest-cost path, homing onto each target on the way."""
    drv = _Counter(ctx)
    rng = np.random.default_rng(seed)
    ids = [n.target_id for n in graph.nodes]
    if target_id not in ids:
        return NavResult(False, f"target {target_id} is not in the graph", target_id, None, (), None, None, 0, 0.0, 0)
    feats = {i: extract(ctx.target_images[i]) for i in ids if i in ctx.target_images}
    m = _Mission.__new__(_Mission)
    m.ctx, m.drv, m.room, m.homings = ctx, drv, room, []
    m.cfg = MissionConfig(homing=homing_config)
    m.vo = None
    m.measure_drives("nav")
    start = None
    moves = 0
    known = {i: (target(i), f) for i, f in feats.items()}
    matcher = known_matcher(known, ctx.camera)
    for attempt in range(max_random_moves + 1):
        ctx.progress("nav-scan", attempt=attempt)
        start = m.scan_and_home(known, matcher, "nav")
        if start is not None:
            break
        moves += 1
        drv.move(float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(0.3, 1.0)))
    if start is None:
        return NavResult(False, "no graph target recognised", target_id, None, (), None, None, drv.images,
                         drv.travel_m, moves)
    path = graph.shortest_path(start, target_id)
    if path.ok:
        ids_path = tuple(path.target_ids)
    else:
        # no connected way in the graph: go straight on the estimates (both poses are known to the back end)
        log.info("graph has no path %s -> %s (%s): driving on the estimates", start, target_id, path.reason)
        ids_path = (start, target_id)
    ctx.progress("nav-path", path=list(ids_path))
    for nxt in ids_path[1:]:
        est = ctx.estimate(target(nxt))
        if est is not None:
            t = np.asarray(est[0], float)
        else:
            n = graph.node(nxt)
            t = np.array([n.x_m, n.y_m, n.theta_rad])
        ok = False
        for _ in range(2):
            m.approach(t)
            if m.home_onto("nav", nxt, feats[nxt], target(nxt)):
                ok = True
                break
        if not ok:
            e = ctx.estimate(ctx.pose_key)
            return NavResult(False, f"homing onto target {nxt} failed", target_id, start, ids_path,
                             tuple(map(float, e[0])) if e else None, e[1] if e else None, drv.images,
                             drv.travel_m, moves)
    e = ctx.estimate(ctx.pose_key)
    return NavResult(True, "reached", target_id, start, ids_path, tuple(map(float, e[0])) if e else None,
                     e[1] if e else None, drv.images, drv.travel_m, moves)


__all__ = ["MissionConfig", "MissionResult", "MissionError", "NavResult", "run_mission", "navigate_to",
           "path_length_m"]
