"""What the mission decides with (`MissionConfig`); defaults are the shipped behaviour."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from service.mission.edge_selection import K_NEAREST, EdgePolicy
from service.mission.errors import MissionError
from service.mission.reloc import RelocConfig
from service.mission.room_config import RoomEstimationConfig
from service.mission.visual_odometry import VisualOdometryConfig


class Planner(enum.StrEnum):
    """Where the search's next stop comes from."""

    OURS = "ours"
    """greedy single-image-cover coverage (`GreedyCoveragePlanner`)."""
    LAWNMOWER = "lawnmower"
    RANDOM = "random"


class DrivePhase(enum.StrEnum):
    """Mission phases whose drives can be measured by vision (`MissionConfig.measured_drives`)."""

    SEARCH = "search"
    GRAPH = "graph"
    NAV = "nav"


@dataclass(frozen=True)
class MissionConfig:
    """Everything the mission decides with; defaults are the shipped behaviour.

    home_on_targets: False runs the search only (detections, no homing, no graph): the coverage bench.
    The ablation switches (`search_unknown`, `use_room_images`, `relocalise`, `recover_by_recognition`,
    `measured_drives`) are on by default; `bench/coverage.py --set` turns them off.
    """

    seed: int = 0
    planner: Planner = Planner.OURS
    room: RoomEstimationConfig = field(default_factory=RoomEstimationConfig)
    homing: Any = None
    relpose: Any = None
    target_thresholds: Any = None
    sic_path: str | None = None
    candidate_spacing_m: float = 0.5
    stop_cost_m: float = 1.5
    lawnmower_spacing_m: float = 1.0
    random_max_step_m: float = 1.5
    max_stops: int = 80
    max_stops_per_excursion: int = 5
    fallback_sic_scale: float = 0.6
    maybe_leads_per_target: int = 2
    """homings a missing target gets from views that recognised it Maybe only (a part of its view, or the
    whole at a pose the cover does not reach); 0 ignores Maybe views
    (`docs/decisions/0053-maybe-views-are-leads.md`)."""
    home_on_targets: bool = True
    build_graph: bool = True
    edges: EdgePolicy = EdgePolicy.AUTO
    """which pairs the graph building drives: all (slide 35), sparse (k nearest, 2-connected, ordered for
    travel), auto (all up to 6 targets, sparse above; `service.mission.edge_selection`)."""
    edge_retries: int = 1
    """rounds in which the edges that failed are driven again after the planned ones: a homing that failed
    once can succeed from another start (`GraphBuildingStage._drive_failed_again`;
    `docs/decisions/0046-retries-and-the-references-whole-view.md`)."""
    edge_neighbours: int = K_NEAREST
    """sparse: nearest neighbours per target before the 2-connectivity augmentation
    (`docs/decisions/0028-sparse-edges-k.md`)."""
    homing_retries: int = 2
    approach_m: float = 0.5
    """homing starts this far behind a known goal pose, facing it."""
    sidestep_offsets_m: tuple[float, ...] = (0.1, -0.1, 0.2, -0.2)
    """after a futile bump (the map keeps the passage open, `RoomMap.mark_blocked`), the leg is tried again
    shifted sideways by each of these in turn (left positive): the robot stands beside the passage it planned,
    its estimate or the map's door 0.1-0.2 m off (`docs/decisions/0041-sidestep-a-futile-bump.md`)."""
    sidestep_backoff_m: float = 0.15
    """a sidestep first backs off this far from the contact."""
    escape_radius_m: float = 1.0
    """an estimate off the free space with no clear hop onto it tries the plain hops to free cells within this
    (`DriveMixin.escape_off_map`): the robot stands on floor, so its estimate or the map is off there."""
    close_passage_sigma_m: float = 0.1
    """a futile bump again where no sidestep got past closes the passage (the free space splits) only when
    the position sigma is below this: half the widest sidestep, so a real passage would have been found
    (`docs/decisions/0043-close-a-passage-nothing-gets-past.md`)."""
    min_find_overlap: float = 0.2
    """a homing onto a recognised target (or, recovering or relocalising from an unknown pose, onto any known
    pose) counts only when its final image shows at least this share of the target image's features above the
    horizon in place (`HomingResult.goal_overlap`): arrivals inside the tolerance 0.40 and more, a box face seen
    from its other side 0.12 (`python -m bench.find_overlap`; `docs/decisions/0044-a-find-must-show-the-whole-view.md`,
    `docs/decisions/0052-every-arrival-shows-its-view.md`)."""
    min_arrival_overlap: float = 0.1
    """... and an arrival at an estimate (the return to the reference, a graph edge's target, a navigation's) at
    least this share of its image's: reference-like views (the start position at the room scan's headings) show
    0.24 and more at arrivals inside the tolerance, target views 0.24 and more after all of a world's changes
    (a later session); a return that ended in another room's look-alike 0.00, and so did a graph edge's homing
    on `corridor` that ended 6 m from its target (`python -m bench.find_overlap`;
    `docs/decisions/0046-retries-and-the-references-whole-view.md`,
    `docs/decisions/0052-every-arrival-shows-its-view.md`)."""
    report_trajectory_nodes: int = 150
    max_scans: int = 6
    """extra room-estimation scans at exploration frontiers (`explore`): a building of several rooms needs
    one per room beyond the first (`docs/decisions/0037-explore-on-diminishing-gain.md`)."""
    explore_gain_fraction: float = 0.1
    """ours: a frontier scan comes before a stop that gains less than this fraction of the best stop's gain
    on the current map (diminishing returns in the known space; 0 = only once it is exhausted,
    `docs/decisions/0037-explore-on-diminishing-gain.md`)."""
    trail_max_sigma_m: float = 0.2
    """a frontier scan's rebuilt map takes the robot's driven trail as free space where both ends of a step
    had a position 1-sigma (largest axis) of at most this (`service.mission.trail`): few poses kept are off
    by more than half a 1.0 m door's clearance (`docs/decisions/0051-the-driven-trail-is-free-space.md`)."""
    off_map_m: float = 0.5
    """the robot stands off the map when the nearest free cell is farther than this (homed onto a target in
    an unscanned room): the next scan is made there (`explore`)."""
    frontier_radius_m: float = 1.5
    frontier_min_unknown_cells: int = 40
    sic_reach_m: float = 3.5
    """cap on the distance a SIC reaches from its image (the table was measured in rooms of a few metres)."""
    search_unknown: bool = True
    """ours: the coverage's search space includes the map's unknown reachable cells (space seen through a
    doorway but not scanned), so stops that look into it score for it (`ConfigGrid.from_room`); a target
    found so stands in unscanned space (`map_found_targets`).
    Measured: `docs/decisions/0013-search-unknown-space.md`."""
    unmapped_target_radius_m: float = 0.3
    """a found target with unknown map cells this close is in unmapped space (`map_found_targets`)."""
    use_room_images: bool = True
    """try every target on the 12 first images of each room-estimation scan (slide 24) and count them as a
    stop there: the scan position is then not imaged again (they are taken anyway)."""
    max_unreached_skips: int = 30
    """stops not reached (robot left where it already imaged) skipped without imaging, at most this many."""
    relocalise: bool = True
    """tie every stop's images to the keyframes with relative poses (`StopRelocaliser`), so odometry drift
    does not move the stops away from where the coverage believes they are."""
    reloc: RelocConfig = field(default_factory=RelocConfig)
    lost_sigma_m: float = 0.35
    """a position 1-sigma above this (or a heading one above `lost_sigma_deg`) ends the excursion: back to
    the reference before the next stop (slide 30: the covariance decides, not only the stop count)."""
    lost_sigma_deg: float = 8.0
    measured_drives: tuple[DrivePhase, ...] = (DrivePhase.SEARCH, DrivePhase.GRAPH, DrivePhase.NAV)
    """phases whose drives have every turn and leg measured by vision (`VisualOdometer`; the images count):
    a 1.2 m door is missed by odometry alone after a long leg (`docs/decisions/0011-visual-odometry-legs.md`)."""
    visual_odometry: VisualOdometryConfig = field(default_factory=VisualOdometryConfig)
    nav_relocalise_retries: int = 2
    """a navigation whose arrival at a target on its path fails relocalises again (slide 36's turn, from where
    the robot stands) and follows the path from the target it homes onto then, at most this many times
    (`docs/decisions/0046-retries-and-the-references-whole-view.md`)."""
    recover_by_recognition: bool = True
    """a failed return to the reference turns around once to recognise the reference or a found target and
    homes onto it (slide 36's relocalisation), then tries the reference again (`return_to_reference`)."""

    def __post_init__(self) -> None:
        if self.reloc is None:
            object.__setattr__(self, "reloc", RelocConfig())
        try:
            object.__setattr__(self, "planner", Planner(self.planner))
        except ValueError:
            raise MissionError(f"planner must be 'ours', 'lawnmower' or 'random', got {self.planner!r}") from None
        try:
            object.__setattr__(self, "edges", EdgePolicy(self.edges))
        except ValueError:
            raise MissionError(f"edges must be one of {[p.value for p in EdgePolicy]}, got {self.edges!r}") from None
        if self.edge_neighbours < 1:
            raise MissionError(f"edge_neighbours must be >= 1, got {self.edge_neighbours}")
        for name in ("edge_retries", "nav_relocalise_retries"):
            if getattr(self, name) < 0:
                raise MissionError(f"{name} must be >= 0, got {getattr(self, name)}")
        try:
            object.__setattr__(self, "measured_drives", tuple(DrivePhase(p) for p in self.measured_drives))
        except ValueError:
            raise MissionError(f"measured_drives must be phases of {[p.value for p in DrivePhase]}, "
                               f"got {self.measured_drives!r}") from None
