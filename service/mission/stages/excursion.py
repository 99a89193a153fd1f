"""Mission stage: one stop of an excursion (12 images, seed slides 26-29) and homing onto what it saw."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from factors.measurements import NodeKey, target
from frontend.features import Features, extract
from frontend.target_match import MatchLevel
from service.mission.coverage import StopPlan
from service.mission.drive import DriveOutcome, pose_estimate
from service.mission.results import Detection, HomingKind
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StopOutcome:
    """What a stop's images found: targets recognised Yes (at most one when homing), the images taken (a find
    ends the stop), and the best Maybe view to follow when nothing was recognised Yes."""

    hits: list[int]
    images_taken: int
    lead: Detection | None = None


class ExcursionStage:
    """Stops of `MissionState`."""

    def run_stop(self, plan: StopPlan, not_found: set[int], stop_index: int) -> StopOutcome:
        """12 images at the stop, every missing target tried on each; homing stops the stop at the first Yes.

        A stop with no Yes keeps its best Maybe view of a target that has homings from Maybe views left
        (`MissionConfig.maybe_leads_per_target`): the search homes from there (`follow_lead`)."""
        hits: list[int] = []
        leads: dict[int, tuple[int, Detection]] = {}  # target -> (inliers, detection) of its best Maybe view
        shots: list[tuple[NodeKey, Features]] = []
        images = []
        n_taken = len(plan.headings_rad)
        for n, h in enumerate(plan.headings_rad):
            self.turn_to(h, measured=False)
            img = self.drv.capture()
            f = extract(img)
            shots.append((self.ctx.pose_key, f))
            images.append(img)
            for tid in sorted(not_found - set(hits)):
                m = self.matcher.score_one(f, tid)
                if m.level is MatchLevel.NO or (m.level is MatchLevel.MAYBE and not self.leads_left(tid)):
                    continue
                det = self.detection(m, stop_index, h, pose_estimate(self.ctx))
                if m.level is MatchLevel.YES:
                    hits.append(tid)
                    self.detections.append(det)
                elif tid not in leads or m.num_inliers > leads[tid][0]:
                    leads[tid] = (m.num_inliers, det)
            if hits and self.cfg.home_on_targets:
                hits, n_taken = hits[:1], n + 1
                break
            if not (not_found - set(hits)):
                n_taken = n + 1  # nothing left to find: the rest of the stop would image nothing new
                break
        if self.cfg.relocalise:
            self.reloc.relocalise(shots, images)
        lead = None
        if not hits and leads and self.cfg.home_on_targets:
            lead = max(leads.values(), key=lambda il: (il[0], -il[1].target_id))[1]
        return StopOutcome(hits=hits, images_taken=n_taken, lead=lead)

    def detection(self, m, stop_index: int, heading_rad: float, pose_est) -> Detection:
        """The `Detection` of a target match `m` seen at `heading_rad` from `pose_est` (reference frame)."""
        rp = m.relpose
        bv = rp is not None and bool(getattr(rp, "bearing_valid", False))
        return Detection(
            target_id=m.target_id, stop_index=stop_index, heading_rad=float(heading_rad), score=float(m.score),
            level=m.level, images_so_far=self.drv.images, travel_so_far_m=self.drv.travel_m,
            pose_est=tuple(float(v) for v in pose_est),
            bearing_rad=float(rp.bearing_rad) if bv else math.nan,
            dtheta_rad=float(rp.dtheta_rad) if rp is not None and math.isfinite(rp.dtheta_rad) else math.nan)

    def leads_left(self, tid: int) -> bool:
        """Whether target `tid` has homings from Maybe views left (its Maybe detections are the ones followed)."""
        used = sum(1 for d in self.detections if d.target_id == tid and d.level is MatchLevel.MAYBE)
        return used < self.cfg.maybe_leads_per_target

    def follow_lead(self, lead: Detection) -> bool:
        """Home onto a target seen Maybe only, from its view (`home_from_view`). The lead joins the detections,
        so it counts against the target's `maybe_leads_per_target`."""
        tid = lead.target_id
        self.detections.append(lead)
        log.info("target %d seen Maybe only (stop %d, heading %.0f deg): homing from that view", tid,
                 lead.stop_index, math.degrees(lead.heading_rad))
        return self.home_from_view(tid, lead.heading_rad)

    def home_from_view(self, tid: int, heading_rad: float) -> bool:
        """Where and as a view saw target `tid` (its latest detection's position, `heading_rad`), home onto it
        (slide 17), and along the view's bearing when that fails (`home_via_ray`)."""
        self.face_room_hit(tid, heading_rad)
        return (self.home_onto(HomingKind.TARGET, tid, self.target_features[tid], target(tid))
                or self.home_via_ray(tid))

    def face_room_hit(self, tid: int, heading_rad: float, near_m: float = 0.3) -> None:
        """Stand where the scan image that recognised `tid` was taken (its detection's position: the scan
        origin) and face its heading. A scan that saw several targets sends the robot to each in turn, and
        the homing onto one takes it away from the origin, where alone the next one was seen."""
        det = next((d for d in reversed(self.detections) if d.target_id == tid), None)
        if det is not None:
            p = pose_estimate(self.ctx)
            x, y = det.pose_est[0], det.pose_est[1]
            if math.hypot(p[0] - x, p[1] - y) > near_m and self.drive_to((x, y), tol_m=0.1) is DriveOutcome.NO_PATH:
                log.info("no path back to the scan origin (%.2f, %.2f) that saw target %d", x, y, tid)
        self.turn_to(heading_rad)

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
        phi, psi = th + det.bearing_rad, wrap_angle(th + det.dtheta_rad)
        free_len = self.room.ray_distance(x, y, phi) - self.cfg.room.robot_radius_m
        for frac in (0.5, 0.25, 0.75):
            s = frac * free_len
            px, py = x + s * math.cos(phi), y + s * math.sin(phi)
            if s < 0.3 or not self.room.is_free(px, py):
                continue
            self.ctx.progress("target-approach", target_id=tid, x_m=round(px, 2), y_m=round(py, 2))
            self.drive_to((px, py), psi, tol_m=0.1)
            if self.home_onto(HomingKind.TARGET, tid, self.target_features[tid], target(tid)):
                return True
        return False
