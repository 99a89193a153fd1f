"""What the mission and navigation report: detections, homings, the mission and navigation results."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from factors.measurements import NodeKey
from frontend.target_match import MatchLevel
from service.mission.coverage import StopPlan
from service.mission.roommap import RoomMap


class HomingKind(enum.StrEnum):
    """What a homing was onto, in which phase."""

    TARGET = "target"
    """a target just recognised in the search."""
    REFERENCE = "reference"
    """back at the reference (slide 30)."""
    GRAPH = "graph"
    """a found target while building the graph (slide 35)."""
    NAV = "nav"
    """a graph target while navigating (slide 36)."""
    RELOCALISE = "relocalise"
    """a known pose recognised from an unknown pose: a navigation's start (slide 36)."""
    RECOVER = "recover"
    """any known pose after a failed return to the reference."""


@dataclass(frozen=True)
class Detection:
    """A target recognised on an image of a stop."""

    target_id: int
    stop_index: int
    heading_rad: float
    score: float
    level: MatchLevel
    images_so_far: int
    travel_so_far_m: float
    pose_est: tuple[float, float, float] = (math.nan,) * 3
    """robot pose estimate when the image was taken (reference frame)."""
    bearing_rad: float = math.nan
    """direction to the target's camera centre seen from the image (body frame), nan if unobservable."""
    dtheta_rad: float = math.nan


@dataclass(frozen=True)
class HomingEvent:
    """One homing: onto what, whether it arrived (and why not), images it took, its final residual (dx, dy, dtheta)."""

    kind: HomingKind
    target_id: int | None
    success: bool
    reason: str
    images: int
    residual: tuple[float, float, float]
    jump_sigmas: float | None = None
    """a successful homing: how far the pose it puts the robot at lies from where the estimate had the robot,
    in sigmas of both (`arrivals.arrival_jump_sigmas`); a stored pose that no longer holds shows here."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", HomingKind(self.kind))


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
    """pairs driven and failed; a pair neither connected nor failed was not planned (sparse graph)."""
    graph_travel_m: float = 0.0
    """travel of the graph building's edge drives (its final return to the reference included)."""
    edge_policy: str = ""
    """the pairs the graph building drove: "all" or "sparse" (`EdgePolicy`, auto resolved); "" without one."""
    target_estimates: dict = field(default_factory=dict)
    room_images: int = 0
    trajectory_est: np.ndarray | None = None
    """(K, 3) estimated robot poses of (a subsample of) the nodes X(k), for the report."""
    wall_s: float = 0.0
    keyframes: tuple = ()
    """the relocaliser's keyframes (`service.mission.reloc.Keyframe`, with their images): the stored map's."""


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
    landmark_id: int | None = None
    """the stored keyframe (id < 0, `navigate_to`'s landmarks) the relocalisation homed onto, if one was."""
    landmark_jump_sigmas: float | None = None
    """... and the first target's homing after it: its `HomingEvent.jump_sigmas` (the keyframe's check)."""
    relocalisations: int = 0
    """relocalisations after a failed arrival on the path (`MissionConfig.nav_relocalise_retries`)."""
    failed_legs: tuple[tuple[int, int], ...] = ()
    """(from, to) targets of the path legs whose arrival failed, on every path tried (a stored map's edge that
    may no longer hold, `service.map_refresh`)."""
