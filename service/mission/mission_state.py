"""The mission's state: one object the stages share (context, counting driver, map, found poses, reports)."""

from __future__ import annotations

import numpy as np

from factors.measurements import REFERENCE, NodeKey
from frontend.features import Features
from frontend.target_match import TargetMatcher
from service.mission.arrivals import ArrivalsMixin
from service.mission.checkpoint import CheckpointMixin
from service.mission.config import MissionConfig
from service.mission.context import target_features
from service.mission.coverage import StopPlan
from service.mission.drive import CountingDriver, DriveMixin
from service.mission.edge_selection import EdgePolicy
from service.mission.reloc import StopRelocaliser
from service.mission.results import Detection, HomingEvent
from service.mission.stages.excursion import ExcursionStage
from service.mission.stages.graph_building import GraphBuildingStage
from service.mission.stages.scanning import RoomScanStage
from service.mission.stages.search import SearchStage


class MissionState(RoomScanStage, SearchStage, ExcursionStage, GraphBuildingStage, ArrivalsMixin, DriveMixin,
                   CheckpointMixin):
    """The state one mission works on; each stage adds its steps as methods (a navigation's is
    `service.mission.navigation.NavigationState`)."""

    def __init__(self, ctx, config: MissionConfig):
        self.init_drive_state(ctx, config, CountingDriver(ctx), None)
        self.trail_from_index = 0  # a mission's drives take the driven trail (no kidnap comes before its end)
        self.rng = np.random.default_rng(config.seed)
        self.ref_key: NodeKey = REFERENCE
        self.ref_features: Features | None = None
        self.ref_image: np.ndarray | None = None
        self.target_features = target_features(ctx)
        self.matcher = TargetMatcher(self.target_features, ctx.camera, config.target_thresholds, config.relpose)
        self.homings: list[HomingEvent] = []
        self.detections: list[Detection] = []
        self.stops: list[StopPlan] = []
        self.scans: list = []
        self.scan_origins: list = []
        self.scans_done = 0
        self.frontiers_unreachable: list[tuple[float, float]] = []
        self.pending_room_pairs: list = []
        """stereo pairs of room-estimation scans not yet tried on the targets (`use_room_images`)."""
        self.pending_hits: list[tuple[int, float]] = []
        """(target id, heading) a room stop recognised and the search has not homed onto yet."""
        self.reloc = StopRelocaliser(ctx, config.reloc, config.relpose)
        self.edge_policy = EdgePolicy.ALL
        """the pairs the graph building drives (`build_graph` resolves `MissionConfig.edges` for the targets)."""
