"""The full mission's checkpoints: the wire round trip, the state read back from a log cut mid-search and
mid-graph (logs written message by message, as the planner and the driver publish them), graph building
that drives only the edges not done, and the CLI's refusal of a log without a checkpoint."""

from __future__ import annotations

import math
import subprocess
import sys
import types

import numpy as np
import pytest

from factors.measurements import REFERENCE, PoseCoincidence, robot, target
from frontend.target_match import MatchLevel
from service import messages as m
from service.mission.checkpoint import (
    CHECKPOINT_PHASE,
    CheckpointError,
    MissionCheckpoint,
    MissionStage,
    last_checkpoint,
)
from service.mission.coverage import StopPlan
from service.mission.results import Detection
from service.mission.roommap import RoomMap
from service.nodes.planner_resume import planner_state_from_log
from service.recorder import McapRecorder

PLANNER = "planner-0a0a0a"
DRIVER = "driver-0b0b0b"
RESUMED_ERROR_RATIO_MAX = 2.5
"""the slow resume test's bound on the resumed run's target error over the unfaulted run's (see the test)."""


def _room(seed: int = 0) -> RoomMap:
    rng = np.random.default_rng(seed)
    free = rng.random((40, 45)) < 0.6
    return RoomMap(walls=rng.normal(size=(4, 4)), obstacle_points=rng.normal(size=(30, 2)), free=free,
                   occupied=~free, origin_x_m=-2.0, origin_y_m=-2.25, resolution_m=0.1,
                   points=rng.normal(size=(200, 3)), unknown=rng.random((40, 45)) < 0.1,
                   evidence=rng.random((40, 45)) < 0.2, rejected_points=rng.normal(size=(5, 3)),
                   futile_bumps_m=[(0.5, -0.25)], closed_passages=[np.array([[3, 4], [3, 5]]), np.array([[9, 9]])])


def _checkpoint(stage, found, connected=(), failed=(), with_image=False, seed=0) -> MissionCheckpoint:
    rng = np.random.default_rng(seed + 100)
    stops = (StopPlan(0.3, -0.2, (0.0, 0.5), (1.5, 2.0)), StopPlan(1.1, 0.7, (1.0,), (0.8,)))
    return MissionCheckpoint(stage=stage, found=tuple(found), room=_room(seed), ref_key="x3",
                             keyframe_keys=("x1", "x2", "x9"), pending_hits=((3, 0.5),),
                             detections=(Detection(target_id=3, stop_index=0, heading_rad=0.5, score=0.9,
                                                   level=MatchLevel.YES, images_so_far=12, travel_so_far_m=0.4,
                                                   pose_est=(0.1, 0.2, 0.5), dtheta_rad=-0.25),),
                             scans=[((0.0, 0.0), rng.normal(size=(50, 3)))], scan_origins=[(0.0, 0.0)], scans_done=1,
                             stops=stops, connected=tuple(connected), failed=tuple(failed), room_images=24,
                             search_images=40, search_travel_m=7.5,
                             ref_image=rng.integers(0, 255, (48, 64), dtype=np.uint8) if with_image else None)


def _rooms_equal(a: RoomMap, b: RoomMap) -> None:
    for name in ("walls", "obstacle_points", "free", "occupied", "points", "unknown", "evidence", "rejected_points"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert (a.origin_x_m, a.origin_y_m, a.resolution_m, a.futile_bumps_m) == \
        (b.origin_x_m, b.origin_y_m, b.resolution_m, b.futile_bumps_m)
    assert [ij.tolist() for ij in a.closed_passages] == [ij.tolist() for ij in b.closed_passages]


def test_a_checkpoint_survives_the_wire_exactly():
    cp = _checkpoint(MissionStage.GRAPH, [2, 1], connected=[(1, 2)], failed=[(1, 3)], with_image=True)
    msg = m.NodeStatus(robot_id="r1", publisher=PLANNER, seq=0, stamp_ns=m.now_ns(), node="planner",
                       state=m.NodeState.RUNNING, phase=CHECKPOINT_PHASE, info=cp.to_info())
    back = MissionCheckpoint.from_info(m.decode(m.encode(msg), m.NodeStatus).info)
    _rooms_equal(back.room, cp.room)
    assert (back.stage, back.found, back.connected, back.failed, back.ref_key) == \
        (MissionStage.GRAPH, (2, 1), ((1, 2),), ((1, 3),), "x3")
    assert back.stops == cp.stops and back.scan_origins == cp.scan_origins and back.scans_done == 1
    assert np.array_equal(back.scans[0][1], cp.scans[0][1]) and np.array_equal(back.ref_image, cp.ref_image)
    assert (back.room_images, back.search_images, back.search_travel_m) == (24, 40, 7.5)
    assert back.keyframe_keys == ("x1", "x2", "x9") and back.pending_hits == ((3, 0.5),)
    d = back.detections[0]
    assert math.isnan(d.bearing_rad) and d.level is MatchLevel.YES  # NaN (unobservable) crosses as null
    assert (d.target_id, d.heading_rad, d.pose_est, d.dtheta_rad) == (3, 0.5, (0.1, 0.2, 0.5), -0.25)


def test_a_checkpoint_of_another_version_or_without_the_reference_image_is_refused():
    info = _checkpoint(MissionStage.SEARCH, []).to_info()
    with pytest.raises(CheckpointError, match="version 2: this planner reads version 1"):
        MissionCheckpoint.from_info({**info, "version": 2})
    with pytest.raises(CheckpointError, match="without the reference image"):
        last_checkpoint([info])
    with pytest.raises(CheckpointError, match="bad array"):
        MissionCheckpoint.from_info({**info, "room": {**info["room"], "free": {"dtype": "|b1", "shape": [3],
                                                                                 "b64": "eJw="}}})


class _Log:
    """A run's log written message by message with the publishers' ids and sequence numbers."""

    def __init__(self, path):
        self.rec = McapRecorder(path, flush_period_s=10.0)
        self.seq: dict[str, int] = {}
        self.cmd = 0
        self.k = 0

    def put(self, suffix: str, cls, publisher: str, **fields) -> None:
        s = self.seq.get(publisher, 0)
        self.seq[publisher] = s + 1
        msg = cls(robot_id="r1", publisher=publisher, seq=s, stamp_ns=m.now_ns(), **fields)
        self.rec.write_message(f"visnav/r1/{suffix}", msg, m.encode(msg))

    def status(self, phase: str, info: dict) -> None:
        self.put("status/planner", m.NodeStatus, PLANNER, node="planner", state=m.NodeState.RUNNING, phase=phase,
                 info=info)

    def move(self, dist_m: float) -> None:
        self.cmd += 1
        self.put("cmd", m.Command, PLANNER, command_id=self.cmd, kind=m.CommandKind.MOVE, beta_rad=0.0, dist_m=dist_m)
        self.put("truth/pose", m.TruthPose, DRIVER, pose_index=self.k + 1, x_m=0.0, y_m=0.0, theta_rad=0.0)
        self.put("odometry", m.Odometry, DRIVER, command_id=self.cmd, from_index=self.k, beta_rad=0.0, dist_m=dist_m,
                 sigma_beta_rad=1e-3, sigma_dist_m=1e-3)
        self.k += 1

    def capture(self) -> np.ndarray:
        """A capture at the current pose: the planner's command and the driver's image (PNG, exact)."""
        from service.messages.images import encode_image

        self.cmd += 1
        img = np.random.default_rng(self.cmd).integers(0, 255, (24, 32), dtype=np.uint8)
        self.put("cmd", m.Command, PLANNER, command_id=self.cmd, kind=m.CommandKind.CAPTURE)
        self.put("camera/capture", m.CameraImage, DRIVER, camera_id="cam", pose_index=self.k, command_id=self.cmd,
                 format=m.ImageFormat.PNG, width_px=32, height_px=24, data=encode_image(img))
        return img

    def declare(self, tid: int) -> None:
        c = PoseCoincidence(robot(self.k), target(tid), 0.0, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-4]))
        self.put("meas/mission", m.MeasurementMsg, PLANNER, pose_index=self.k, measurement=c)

    def close(self) -> None:
        self.rec.close()


def _mission_log(path, cut: str) -> None:
    """Room mapped (checkpoint with the reference image), a search finding target 2 then 3 (each find
    checkpointed), then graph building edge (2, 3): cut "search" after target 3's declaration, before its
    checkpoint (a kill -9 between the two); cut "graph" after the first edge's checkpoint."""
    lg = _Log(path)
    lg.put("meas/mission", m.MeasurementMsg, PLANNER, pose_index=0,
           measurement=PoseCoincidence(robot(0), REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-8, 1e-8, 1e-10])))
    lg.status("start", {"targets_total": 3})
    images = {}
    for _ in range(3):
        images[f"x{lg.k}"] = lg.capture()
        lg.capture()  # a second image at the same pose: the keyframe is the first
        lg.move(0.0)
    lg.status(CHECKPOINT_PHASE, _checkpoint(MissionStage.SEARCH, [], with_image=True).to_info())
    lg.move(1.0)
    lg.declare(2)
    lg.status(CHECKPOINT_PHASE, _checkpoint(MissionStage.SEARCH, [2], seed=1).to_info())
    lg.move(0.5)
    lg.declare(3)
    if cut == "graph":
        lg.status(CHECKPOINT_PHASE, _checkpoint(MissionStage.SEARCH, [2, 3], seed=2).to_info())
        lg.status(CHECKPOINT_PHASE, _checkpoint(MissionStage.GRAPH, [2, 3], seed=2).to_info())
        lg.move(0.7)
        lg.declare(2)  # the edge's homings state coincidences with found targets again
        lg.move(0.7)
        lg.declare(3)
        lg.status(CHECKPOINT_PHASE, _checkpoint(MissionStage.GRAPH, [2, 3], connected=[(2, 3)], seed=3).to_info())
    lg.close()
    return images


def test_the_mission_state_is_read_back_from_a_log_cut_mid_search(tmp_path):
    images = _mission_log(tmp_path / "run.mcap", "search")
    st = planner_state_from_log(str(tmp_path / "run.mcap"))
    assert (st.pose_index, st.last_command_id, st.travel_m) == (5, 11, pytest.approx(1.5))
    res = st.full_mission()
    cp = res.checkpoint
    assert cp.stage is MissionStage.SEARCH and cp.found == (2,)
    assert res.found() == [2, 3]  # target 3 was declared; the crash came before its checkpoint
    _rooms_equal(cp.room, _room(1))  # the last checkpoint's map
    np.testing.assert_array_equal(cp.ref_image, _checkpoint(MissionStage.SEARCH, [], with_image=True).ref_image)
    assert (res.images_taken, res.travel_m) == (6, pytest.approx(1.5))
    # the keyframes' images: the first capture at each pose; x9 was never imaged
    assert sorted(res.keyframe_images) == ["x1", "x2"]
    for key, img in res.keyframe_images.items():
        np.testing.assert_array_equal(img, images[key])


def test_the_mission_state_is_read_back_from_a_log_cut_mid_graph(tmp_path):
    _mission_log(tmp_path / "run.mcap", "graph")
    res = planner_state_from_log(str(tmp_path / "run.mcap")).full_mission()
    cp = res.checkpoint
    assert cp.stage is MissionStage.GRAPH and cp.connected == ((2, 3),) and cp.failed == ()
    assert res.found() == [2, 3] and cp.ref_image is not None
    _rooms_equal(cp.room, _room(3))


class _GraphStub:
    """`GraphBuildingStage` with the drives recorded (every homing succeeds except onto target 4)."""

    from service.mission.stages.graph_building import GraphBuildingStage as _Stage

    build_graph, _drive_edge, _drive_failed_again = _Stage.build_graph, _Stage._drive_edge, _Stage._drive_failed_again
    room = None  # straight-line distances between the targets

    def __init__(self):
        from service.mission.edge_selection import EdgePolicy

        self.driven, self.checkpoints = [], []
        self.ctx = self
        self.cfg = types.SimpleNamespace(edges=EdgePolicy.AUTO, edge_neighbours=2, edge_retries=1)  # all pairs

    def estimate(self, key):
        return np.array([float(key.index), 0.0, 0.0]), 1e-4 * np.eye(3)

    def progress(self, phase, **info):
        pass

    def go_to_target(self, tid):
        self.driven.append(tid)
        return tid != 4

    def return_to_reference(self):
        self.driven.append("r")

    def lost(self):
        return False

    def checkpoint(self, stage, found, connected=(), failed=()):
        self.checkpoints.append((stage, sorted(connected), sorted(failed)))


def test_resumed_graph_building_drives_only_the_edges_not_done():
    g = _GraphStub()
    connected, failed = g.build_graph([1, 2, 3, 4], connected_before={(1, 2), (1, 3)}, failed_before={(1, 4)})
    assert connected == {(1, 2), (1, 3), (2, 3)} and failed == {(1, 4), (2, 4), (3, 4)}
    # the edges that failed in this run are driven once more (not the resumed mission's 1-4): 2-4 fails at 4
    # again, so 3-4 is not driven a second time; then home
    assert g.driven == [2, 3, 2, 2, 4, "r", 3, 4, "r", 2, 4, "r", "r"]
    assert [c[0] for c in g.checkpoints] == [MissionStage.GRAPH] * 4
    assert g.checkpoints[-1][1:] == ([(1, 2), (1, 3), (2, 3)], [(1, 4), (2, 4), (3, 4)])


def test_the_cli_refuses_a_full_mission_resume_from_a_log_without_a_checkpoint(tmp_path):
    lg = _Log(tmp_path / "run.mcap")
    lg.status("start", {"targets_total": 3})
    lg.move(0.5)
    lg.close()
    p = subprocess.run([sys.executable, "-m", "service.cli", "node", "planner", "--mission", "full", "--resume",
                        str(tmp_path / "run.mcap")], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert "holds no full-mission checkpoint" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_the_planner_killed_mid_search_resumes_the_full_mission(tmp_path):
    """The full small mission, every node its own `visnav node` process: the planner gets kill -9 once the
    first target is found and is started again with `--mission full --resume LOG`. The mission goes on (the
    room mapped once, resumed at the search), finds every target, every edge ok, and its target error is
    within `RESUMED_ERROR_RATIO_MAX` of the unfaulted run of the same seed (`bench.faults.restart_run`).
    The ratio depends on when the kill falls (a kill mid-homing is redone from the reference: other images,
    other links); in the runs made, the 1 s here fell while the robot turned at the reference (docs/decisions/0031)."""
    from bench.faults import FULL_FAULT, restart_run

    base = restart_run(tmp_path, 0, None, mission="full")
    assert base["completed"], base
    r = restart_run(tmp_path, 0, FULL_FAULT, 0, 1.0, mission="full")
    assert r["completed"] and r["mid_mission"] and r["restarted"], r
    assert r["found_before_fault"] and r["resumed_at"] == ["search"], r
    assert r["edges_ok"] == r["edges"] == 3 and r["summary_ok"], r
    # at millimetres the ratio scatters with the kill time (1.01-2.16 in docs/decisions/0031); a planner that
    # starts a new mission instead measured 5.6x: the test holds 2.5x, the faults bench reports the ratio
    assert np.median(r["errors_m"]) <= RESUMED_ERROR_RATIO_MAX * np.median(base["errors_m"]), (
        r["errors_m"], base["errors_m"])


def test_a_restored_mission_searches_only_for_the_targets_not_found_on_the_replayed_coverage():
    """`restore` puts the checkpoint's map, scans, stops, reference and the logged counts in place; the
    search with every target found before drives nothing and its coverage is that of the restored stops."""
    from types import SimpleNamespace

    from service.mission.checkpoint import FullMissionResume
    from service.mission.config import MissionConfig
    from service.mission.coverage import ConfigGrid, CoverageState, StencilCache, apply_stop
    from service.mission.mission import MissionState
    from service.mission.sic import analytic_sic

    cp = _checkpoint(MissionStage.SEARCH, [1], with_image=True)
    cp.ref_image = np.random.default_rng(5).integers(0, 255, (240, 320), dtype=np.uint8)
    maps = []
    calls = []
    ctx = SimpleNamespace(map_changed=lambda room, cov: maps.append(room), progress=lambda *a, **k: None)
    from service.mission.reloc import StopRelocaliser

    m = SimpleNamespace(ctx=ctx, cfg=MissionConfig(), drv=SimpleNamespace(images=0, travel_m=0.0),
                        reloc=StopRelocaliser(ctx),
                        target_features={1: None, 2: None, 3: None}, pending_room_pairs=[],
                        rng=np.random.default_rng(0), measure_drives=lambda phase: calls.append(phase))
    m.planner = lambda sic, stencils: MissionState.planner(m, sic, stencils)
    MissionState.restore(m, FullMissionResume(cp, declared=(1, 3), images_taken=61, travel_m=12.5,
                                              keyframe_images={"x2": cp.ref_image}))
    assert [str(kf.key) for kf in m.reloc.keyframes] == ["x2"]  # x1, x9: no image logged
    assert m.room is cp.room and maps == [cp.room] and m.stops == list(cp.stops) and m.scans_done == 1
    assert m.pending_hits == [(3, 0.5)] and [d.target_id for d in m.detections] == [3]
    assert str(m.ref_key) == "x3" and m.ref_features is not None and (m.drv.images, m.drv.travel_m) == (61, 12.5)
    sic = analytic_sic()
    found, state, _ = MissionState.search(m, sic, FullMissionResume(cp, declared=(2, 3)).found())
    assert found == [1, 2, 3] and m.stops == list(cp.stops)
    want = CoverageState.empty(ConfigGrid.from_room(cp.room, m.cfg.search_unknown))
    cache = StencilCache(sic, cp.room.resolution_m, max_radius_m=m.cfg.sic_reach_m)
    for st in cp.stops:
        apply_stop(want, cache, st)
    assert state.covered_fraction() == want.covered_fraction() > 0
    assert np.array_equal(state.yes, want.yes)


def test_a_resumed_mission_goes_on_from_the_reference_only_when_it_stands_there():
    from types import SimpleNamespace

    from service.mission.checkpoint import AT_REFERENCE_M
    from service.mission.mission import MissionState

    est = {REFERENCE: (np.array([0.0, 0.0, 0.0]), np.eye(3) * 1e-6)}
    lost = [False]
    m = SimpleNamespace(ctx=SimpleNamespace(pose_key=robot(74), estimate=est.get), ref_key=REFERENCE,
                        lost=lambda: lost[0])
    assert not MissionState.standing_at_reference(m)  # no estimate of the pose
    est[robot(74)] = (np.array([0.6 * AT_REFERENCE_M, 0.0, 1.2]), np.eye(3) * 1e-4)  # turned in place on it
    assert MissionState.standing_at_reference(m)
    lost[0] = True
    assert not MissionState.standing_at_reference(m)
    lost[0] = False
    est[robot(74)] = (np.array([0.0, 1.5 * AT_REFERENCE_M, 0.0]), np.eye(3) * 1e-4)
    assert not MissionState.standing_at_reference(m)
