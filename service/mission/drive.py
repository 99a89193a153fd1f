"""The mission's motion primitives: a counting driver, turns and planned drives over the room map."""

from __future__ import annotations

import logging
import math
from enum import Enum

import numpy as np

from service.mission.config import DrivePhase, MissionConfig
from service.mission.errors import MissionError
from service.mission.reloc import position_sigma_m
from service.mission.roommap import RoomMap
from service.mission.trail import driven_trail_m, open_trail
from service.mission.visual_odometry import VisualOdometer
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)

SAME_BUMP_M = 0.15
"""a futile bump this close to one no sidestep got past is not sidestepped again (the same post)."""


class DriveOutcome(Enum):
    """How a planned drive ended."""

    REACHED = "reached"
    """within the tolerance of the goal (by the estimate)"""
    BLOCKED = "blocked"
    """the last attempt ended in a bump (the fourth, or a futile one no sidestep passed): the robot stands
    short of the goal"""
    OFF_MAP = "off_map"
    """the goal lies off the map's free space: the robot stands where the path ends instead, at the free cell
    nearest the goal on its side of any wall evidence (`RoomMap.plan_path`)"""
    NO_PATH = "no_path"
    """the room map has no path from here to the goal"""


class CountingDriver:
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


class CountedContext:
    """The context with motion and capture routed through the counter (room estimation uses it)."""

    def __init__(self, ctx, drv: CountingDriver):
        self._ctx, self._drv = ctx, drv

    def __getattr__(self, name):
        return getattr(self._ctx, name)

    def capture(self):
        return self._drv.capture()

    def move(self, beta_rad, dist_m):
        return self._drv.move(beta_rad, dist_m)


def pose_estimate(ctx) -> np.ndarray:
    """(3,) estimated robot pose now (reference frame); `MissionError` when the estimator holds none."""
    est = ctx.estimate(ctx.pose_key)
    if est is None:
        raise MissionError(f"no estimate for the robot pose {ctx.pose_key}: is the reference anchored?")
    return np.asarray(est[0], float)


DRIVE_STATE = ("ctx", "cfg", "drv", "vo", "room", "unpassed_bumps_m", "trail_from_index")
"""the attributes `DriveMixin` works on (`init_drive_state` makes them; a `NavigationState` has these and its
homings alone)."""


class DriveMixin:
    """Turns and drives of `MissionState` (needs the attributes in `DRIVE_STATE`)."""

    def init_drive_state(self, ctx, config: MissionConfig, drv, room: RoomMap | None) -> None:
        """Make the attributes in `DRIVE_STATE` (the mission's and the navigation's state both start here)."""
        self.ctx = ctx
        self.cfg = config
        self.drv = drv
        self.room = room
        self.vo: VisualOdometer | None = None
        """set: drives go through it (turns and legs measured by vision), else plain odometry."""
        self.unpassed_bumps_m: list[tuple[float, float]] = []
        """robot positions (x, y) of futile bumps no sidestep got past (`drive_to`)."""
        self.trail_from_index: int | None = None
        """the first robot pose whose driven trail a drive with no path has not taken yet (`_open_trail`);
        None: drives take no trail (a navigation: its kidnaps join poses no drive joined)."""

    def measure_drives(self, phase: DrivePhase) -> None:
        """From now on the turns and legs of `drive_to` / `turn_to` are measured by vision when `phase` is
        one of `measured_drives`, else plain odometry."""
        if phase not in self.cfg.measured_drives:
            self.vo = None
        elif self.vo is None:
            self.vo = VisualOdometer(self.ctx, self.drv, self.cfg.visual_odometry, self.cfg.relpose)

    def _move(self, beta_rad: float, dist_m: float):
        return (self.vo or self.drv).move(beta_rad, dist_m)

    # ------------------------------------------------------------ motion
    def turn_to(self, heading_rad: float, measured: bool = True) -> None:
        """Turn in place to a heading (estimated frame); `measured=False`: plain odometry (a stop's own
        images measure its turns, `StopRelocaliser`)."""
        th = pose_estimate(self.ctx)[2]
        b = wrap_angle(heading_rad - th)
        if abs(b) > 1e-4:
            (self._move if measured else self.drv.move)(b, 0.0)

    def drive_to(self, goal_xy: tuple[float, float], heading_rad: float | None = None,
                 tol_m: float = 0.15) -> DriveOutcome:
        """Follow a planned path over the room map's free space to goal (estimated frame), planning again
        after each bump that changed the map (up to four attempts). A bump that closed nothing is sidestepped
        (`_pass_beside`) and ends the drive when no sidestep passes. Then turn to `heading_rad` unless there
        was no path."""
        room = self.room
        outcome = DriveOutcome.BLOCKED
        escaped = False
        for _attempt in range(4):
            p = pose_estimate(self.ctx)
            if math.hypot(goal_xy[0] - p[0], goal_xy[1] - p[1]) < tol_m:
                outcome = DriveOutcome.REACHED
                break
            path = room.plan_path((p[0], p[1]), goal_xy) if room is not None else [(p[0], p[1]), goal_xy]
            if path is None and not escaped and room.join_cell(p[0], p[1]) is None:
                escaped = True
                if self.escape_off_map():
                    continue
            if path is None and room is not None and (n := self._open_trail()):
                log.info("no path from (%.2f, %.2f) to (%.2f, %.2f): the driven trail freed %d cells", p[0], p[1],
                         *goal_xy, n)
                continue
            if path is None and room is not None and (n := room.reopen_passage((p[0], p[1]), (0.0, 0.0))):
                log.info("no path from (%.2f, %.2f) back to the frame's origin, though the robot came from there: "
                         "a passage the map had closed reopened (%d cells)", p[0], p[1], n)
                continue
            if path is None:
                log.info("no path from (%.2f, %.2f) to (%.2f, %.2f)", p[0], p[1], *goal_xy)
                return DriveOutcome.NO_PATH
            self.ctx.progress("plan", waypoints=[[float(v) for v in q] for q in path])
            blocked = False
            for wp in path[1:]:
                rep = self._straight_to(wp)
                if rep is not None and rep.blocked:
                    futile = self._mark_blocked(wp) == 0
                    if futile and self._pass_beside(wp):
                        continue
                    blocked = True
                    break
            if not blocked:
                end = path[-1]
                off = math.hypot(goal_xy[0] - end[0], goal_xy[1] - end[1]) >= tol_m
                outcome = DriveOutcome.OFF_MAP if off else DriveOutcome.REACHED
                break
            if futile:
                break  # the map did not change: the next plan would be the same leg into the same contact
        if outcome is DriveOutcome.BLOCKED:
            log.info("drive to (%.2f, %.2f) blocked on every attempt", *goal_xy)
        elif outcome is DriveOutcome.OFF_MAP:
            log.info("drive to (%.2f, %.2f) ends at (%.2f, %.2f): the goal lies off the map's free space",
                     *goal_xy, *path[-1])
        if heading_rad is not None:
            self.turn_to(heading_rad)
        return outcome

    def escape_off_map(self) -> bool:
        """The estimate stands off the free space and every near hop onto it crosses wall evidence or a futile
        contact (`RoomMap.join_cell` is None), so no plan starts here. Yet the robot stands on floor: its
        estimate or the map is off by a few decimetres (`three_rooms`: 0.3 m, in a doorway beside its post).
        Drive the plain hops to the nearest free cell in each of eight directions within `escape_radius_m`,
        nearest first, until one is not blocked; a bump on the way changes no map cell (the estimate is
        what is off). True when a hop got through."""
        p = pose_estimate(self.ctx)
        c = self.room.free_centres()
        d = np.hypot(c[:, 0] - p[0], c[:, 1] - p[1])
        near = np.nonzero(d <= self.cfg.escape_radius_m)[0]
        near = near[np.argsort(d[near], kind="stable")]
        sector = np.floor((np.arctan2(c[near, 1] - p[1], c[near, 0] - p[0]) + math.pi) / (math.pi / 4)).astype(int)
        hops: dict[int, int] = {}  # sector -> its nearest free cell, in order of distance
        for k, s in zip(near.tolist(), sector.tolist()):
            hops.setdefault(s, k)
        for k in hops.values():
            xy = (float(c[k, 0]), float(c[k, 1]))
            rep = self._straight_to(xy)
            if rep is None or not rep.blocked:
                log.info("no clear hop from (%.2f, %.2f) onto the map's free space: the plain hop to (%.2f, %.2f) "
                         "got through", p[0], p[1], *xy)
                return True
        log.info("no clear hop from (%.2f, %.2f) onto the map's free space, and none of %d plain hops within "
                 "%.1f m got through", p[0], p[1], len(hops), self.cfg.escape_radius_m)
        return False

    def _straight_to(self, xy: tuple[float, float]):
        """Turn towards `xy` and drive straight there (estimated frame); the motion's report, None when the
        robot already stands there."""
        p = pose_estimate(self.ctx)
        d = math.hypot(xy[0] - p[0], xy[1] - p[1])
        if d < 1e-3:
            return None
        return self._move(wrap_angle(math.atan2(xy[1] - p[1], xy[0] - p[0]) - p[2]), d)

    def approach(self, goal: np.ndarray) -> None:
        """Stand `approach_m` behind a pose, facing its heading, so homing sees the goal ahead (slide 17). A
        stand-off on free space whose straight line to the pose crosses wall evidence is across a divider
        from it: the next nearer one is taken."""
        back = self.cfg.approach_m
        for d in (back, 0.6 * back, 0.0):
            x, y = goal[0] - d * math.cos(goal[2]), goal[1] - d * math.sin(goal[2])
            if self.room is None or d == 0.0 or (self.room.is_free(x, y)
                                                  and self.room.hop_clear((x, y), (goal[0], goal[1]))):
                self.drive_to((x, y), float(goal[2]), tol_m=0.08)
                return

    def _pass_beside(self, wp) -> bool:
        """A futile bump on the leg to `wp`: the map keeps the passage open, so the robot is likely beside
        where it believes. Back off and drive the leg again shifted sideways by each `sidestep_offsets_m`
        in turn; True when one shifted leg got through."""
        p0 = pose_estimate(self.ctx)
        if any(math.hypot(p0[0] - x, p0[1] - y) < SAME_BUMP_M for x, y in self.unpassed_bumps_m):
            self._close_passage(wp)
            return False
        phi = math.atan2(wp[1] - p0[1], wp[0] - p0[0])
        ux, uy = math.cos(phi), math.sin(phi)
        back = self.cfg.sidestep_backoff_m
        for s in self.cfg.sidestep_offsets_m:
            start = (p0[0] - back * ux - s * uy, p0[1] - back * uy + s * ux)
            end = (wp[0] - s * uy, wp[1] + s * ux)
            for xy in (start, end):
                rep = self._straight_to(xy)
                if rep is not None and rep.blocked:
                    break
            else:
                log.info("passed beside a futile bump, %+.2f m off the planned leg", s)
                return True
        log.info("no sidestep of %s m passed the futile bump", self.cfg.sidestep_offsets_m)
        self.unpassed_bumps_m.append((float(p0[0]), float(p0[1])))
        return False

    def _open_trail(self) -> int:
        """Free the map's cells along the trail driven since the last call (`service.mission.trail`): a
        homing may have taken the robot where the map has no path, through a door the scans did not free.
        Returns the number of cells freed (0 without `trail_from_index`)."""
        if self.trail_from_index is None or self.room is None:
            return 0
        last = self.ctx.pose_key.index
        trail = driven_trail_m(self.ctx, last, self.cfg.trail_max_sigma_m, first_index=self.trail_from_index)
        self.trail_from_index = last
        return open_trail(self.room, trail, self.cfg.room.robot_radius_m)

    def _close_passage(self, wp) -> None:
        """A futile bump where no sidestep got past before: the passage the map keeps open there is none
        (l_room: free space leaked through a gap in a wall's evidence, and 50 stops were planned beyond it,
        each drive ending in the same bump). Its cells are closed even though the free space splits, when
        the robot knows well where it stands (a mislocalised robot's bumps would cut a real door), and not
        when that cuts the robot off from the frame's origin (`RoomMap.mark_blocked`'s `keep_xy`):
        `three_rooms` closed its only door back to the reference that way, 0.1 m from the true pose."""
        e = self.ctx.estimate(self.ctx.pose_key)
        if e is None or position_sigma_m(e[1]) > self.cfg.close_passage_sigma_m:
            return
        p = pose_estimate(self.ctx)
        th = math.atan2(wp[1] - p[1], wp[0] - p[0])
        closed = self.room.mark_blocked(p[0], p[1], th, self.cfg.room.robot_radius_m, split_ok=True,
                                        keep_xy=(0.0, 0.0))
        log.info("no way past (%.2f, %.2f) again: %d cells closed there", p[0], p[1], closed)

    def _mark_blocked(self, wp) -> int | None:
        """An obstacle the stereo pairs did not see: close the cells ahead of the robot in the map. Returns the
        number of cells closed, None when the map was left as it is (no map, or the robot is lost)."""
        if self.room is None:
            return None
        e = self.ctx.estimate(self.ctx.pose_key)
        if e is not None and position_sigma_m(e[1]) > self.cfg.lost_sigma_m:
            # the robot does not know well where it is: closing cells there would damage the map
            log.info("blocked with a position sigma of %.2f m: map left as it is", position_sigma_m(e[1]))
            return None
        p = pose_estimate(self.ctx)
        th = math.atan2(wp[1] - p[1], wp[0] - p[0])
        # `RoomMap.mark_blocked` never splits the free space: a bumped door post narrows the door, it
        # does not shut it (a closed disc would fail every later plan through the door)
        closed = self.room.mark_blocked(p[0], p[1], th, self.cfg.room.robot_radius_m)
        log.info("blocked near (%.2f, %.2f): %d map cells closed", p[0], p[1], closed)
        return closed
