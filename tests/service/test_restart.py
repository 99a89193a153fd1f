"""Node restarts: log segments, the estimator's resume with a tail after its last checkpoint (and forged
logged messages refused), the driver's resume and repeated commands, the planner's mission state; the slow
tier kills nodes of the multi-process deployment and restarts them with the documented command."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from factors.measurements import REFERENCE, NodeKind, PoseCoincidence
from service import messages as m
from service.bus import Bus
from service.config import ServiceConfig
from service.log_segments import log_segments, next_segment, read_run, segment_path
from service.mcap_log import read_log
from service.nodes.estimator import CHECKPOINT_PHASE
from service.nodes.runner import run_all
from service.recorder import McapRecorder
from visnav.se2 import wrap_angle

CUT_AT_CHECKPOINT = 4
"""The estimator's records in the cut log stop after its 4th checkpoint (a kill -9 mid-mission)."""


@pytest.fixture(scope="module")
def scripted_log(tmp_path_factory) -> tuple[Path, dict]:
    tmp = tmp_path_factory.mktemp("restart")
    cfg = ServiceConfig(log_dir=str(tmp)).with_overrides(**{"recorder.flush_period_s": 0.1, "sim.world": "small"})
    out = run_all(cfg, mission="scripted", run_dir=tmp / "run")
    return Path(out.log_path), out.summary


def _nodes_of(graph: dict) -> np.ndarray:
    return np.asarray([[n["target_id"], n["x_m"], n["y_m"], n["theta_rad"]] for n in graph["nodes"]], float)


def _rewrite(src: Path, dst: Path, keep, extra=()) -> None:
    """`src`'s messages for which keep(index, key, msg) holds, then `extra` (key, msg) pairs, into `dst`."""
    rec = McapRecorder(dst, flush_period_s=10.0)
    for i, lm in enumerate(read_run(src)):
        if keep(i, lm.key, lm.msg):
            rec.write_message(lm.key, lm.msg, m.encode(lm.msg))
    for key, msg in extra:
        rec.write_message(key, msg, m.encode(msg))
    rec.close()


def test_log_segments_are_numbered_and_never_overwritten(tmp_path):
    first = tmp_path / "run.mcap"
    assert next_segment(first) == first and log_segments(first) == []
    first.write_bytes(b"x")
    assert next_segment(first) == tmp_path / "run.1.mcap"
    segment_path(first, 1).write_bytes(b"y")
    assert next_segment(first) == tmp_path / "run.2.mcap"
    assert log_segments(first) == [first, tmp_path / "run.1.mcap"]
    assert first.read_bytes() == b"x"


def test_estimator_resumes_the_inputs_after_its_last_checkpoint(scripted_log, tmp_path):
    """The estimator's own records stop at a checkpoint mid-mission; every input after it is in the log
    (the recorder went on): the resumed estimator reaches the run's graph and bookkeeping; a forged logged
    command and odometry (a publisher that is not the planner, an id never issued) are refused."""
    from service.nodes.estimator import EstimatorNode

    log_path, summary = scripted_log
    logged = read_run(log_path)
    ckpt_at = [i for i, lm in enumerate(logged) if lm.suffix == "status/estimator" and lm.msg.phase == CHECKPOINT_PHASE]
    assert len(ckpt_at) > CUT_AT_CHECKPOINT + 2
    cut = ckpt_at[CUT_AT_CHECKPOINT - 1]
    own = ("estimator/applied", "status/estimator", "estimate/pose", "map/target_graph")
    forged_cmd = m.Command(robot_id="r1", publisher="intruder-0f0f0f", seq=0, stamp_ns=m.now_ns(), command_id=999,
                           kind=m.CommandKind.MOVE, beta_rad=0.0, dist_m=3.0)
    forged_odo = m.Odometry(robot_id="r1", publisher="intruder-0f0f0f", seq=1, stamp_ns=m.now_ns(), command_id=999,
                            from_index=5, beta_rad=0.0, dist_m=3.0, sigma_beta_rad=1e-3, sigma_dist_m=1e-3)
    cut_log = tmp_path / "cut.mcap"
    _rewrite(log_path, cut_log, lambda i, k, msg: i <= cut or k.split("/", 2)[2] not in own,
             extra=[("visnav/r1/cmd", forged_cmd), ("visnav/r1/odometry", forged_odo)])
    full_last = logged[ckpt_at[-1]].msg.info
    with Bus("r1") as bus:
        est = EstimatorNode(bus.node("estimator"), resume_log=str(cut_log))
        try:
            g = est.current_graph().to_dict()
            assert len(est.applied) == full_last["applied"]
            assert est.processed_seq == full_last["processed_seq"]
            assert est.next_odo_index == full_last["next_odo_index"] == 5
            used = {c for lm in logged if lm.suffix == "status/estimator" and lm.msg.phase == CHECKPOINT_PHASE
                    for c in lm.msg.info["used"]}
            assert est.used_commands == used and len(used) == 5
            assert 999 not in est.commands
            assert est.node.counters.rejected == {"unknown_commander": 1, "unknown_driver": 1}
        finally:
            est.close()
    np.testing.assert_allclose(_nodes_of(g), _nodes_of(summary["graph"]), atol=1e-9)


def test_driver_resumes_at_its_last_true_pose_and_answers_repeated_commands_without_moving(scripted_log):
    from service.nodes.driver import DriverNode, make_sim_robot
    from service.nodes.planner import PlannerNode

    log_path, _ = scripted_log
    truths = [msg for _, msg in read_log(log_path).messages("/truth/pose")]
    last = max(truths, key=lambda t: t.pose_index)
    with Bus("r1") as bus:
        robot = make_sim_robot("small")
        drv = DriverNode(bus.node("driver"), robot, resume_log=str(log_path))
        assert drv.pose_index == last.pose_index == 5
        assert robot.true_pose == pytest.approx((last.x_m, last.y_m, last.theta_rad))
        planner = PlannerNode(bus.node("planner"), timeout_s=10, wait_for=("driver",))
        got = []
        bus.node("watch").subscribe("odometry", lambda k, o: got.append(o), m.Odometry)
        cmd = planner.ctx._cmd
        for _ in range(2):  # the same id twice: one motion, the same answer twice
            cmd.send(m.Command, command_id=50, kind=m.CommandKind.MOVE, beta_rad=0.0, dist_m=0.2, meas_seq=-1)
        deadline = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert [(o.command_id, o.from_index, o.dist_m) for o in got] == [(50, 5, got[0].dist_m)] * 2
        assert drv.pose_index == 6


def test_a_driver_killed_before_its_last_true_pose_dead_reckons_the_logged_odometry(scripted_log, tmp_path):
    from service.nodes.driver import DriverNode, make_sim_robot

    log_path, _ = scripted_log
    logged = read_run(log_path)
    last_truth = max((i for i, lm in enumerate(logged) if lm.suffix == "truth/pose"),
                     key=lambda i: logged[i].msg.pose_index)
    want = logged[last_truth].msg
    cut_log = tmp_path / "no_last_truth.mcap"
    _rewrite(log_path, cut_log, lambda i, k, msg: i != last_truth)
    with Bus("r1") as bus:
        robot = make_sim_robot("small")
        drv = DriverNode(bus.node("driver"), robot, resume_log=str(cut_log))
        assert drv.pose_index == want.pose_index == 5
        odo = max((lm.msg for lm in logged if lm.suffix == "odometry"), key=lambda o: o.from_index)
        assert odo.dist_m == 0.0  # the last leg is a turn: the position is exact, the heading within the noise
        assert robot.true_pose[:2] == pytest.approx((want.x_m, want.y_m), abs=1e-9)
        assert abs(wrap_angle(robot.true_pose[2] - want.theta_rad)) < 4 * odo.sigma_beta_rad


class _RecordingContext:
    """A MissionContext that records what the mission does (no robot, no estimator)."""

    def __init__(self, k: int):
        self.k, self.calls, self.images_taken, self.travel_m = k, [], 0, 0.0

    @property
    def pose_key(self):
        from factors.measurements import robot

        return robot(self.k)

    def move(self, beta, d):
        self.calls.append(("move", self.k))
        self.k += 1

    def capture(self):
        self.calls.append(("capture", self.k))
        self.images_taken += 1

    def add(self, meas):
        self.calls.append(("add", meas.from_key.index, str(meas.to_key)))

    def progress(self, phase, **info):
        pass

    def target_graph(self, connected=None, failed=None):
        self.calls.append(("graph",))


def test_planner_takes_up_the_logged_mission_state_and_does_not_redo_it(scripted_log, tmp_path):
    """A log cut after the planner's excursion step 1 (X(2), target 1 declared at X(1)): the state read
    back, and the excursion resumed from it moves only the remaining legs and declares only target 2."""
    from service.nodes.planner import scripted_excursion
    from service.nodes.planner_resume import planner_state_from_log

    log_path, _ = scripted_log
    logged = read_run(log_path)
    cut = next(i for i, lm in enumerate(logged) if lm.suffix == "status/planner"
               and lm.msg.phase == "excursion" and lm.msg.info.get("step") == 1)
    cut_log = tmp_path / "cut.mcap"
    _rewrite(log_path, cut_log, lambda i, k, msg: i <= cut)
    st = planner_state_from_log(str(cut_log))
    assert (st.pose_index, st.targets_declared, st.anchored, st.returned_to_reference) == (2, {1: 1}, True, False)
    assert st.images_taken == 3 and st.travel_m == pytest.approx(1.0, abs=0.05)
    assert st.last_command_id == max(lm.msg.command_id for lm in logged[:cut + 1] if lm.suffix == "cmd")
    ctx = _RecordingContext(st.pose_index)
    out = scripted_excursion(ctx, st)
    assert ctx.calls == [("capture", 2), ("move", 2), ("capture", 3), ("add", 3, "t2"), ("move", 3), ("capture", 4),
                         ("move", 4), ("add", 5, "r0"), ("graph",)]
    assert out["targets"] == [1, 2]
    full = planner_state_from_log(str(log_path))
    assert full.pose_index == 5 and full.returned_to_reference and full.targets_declared == {1: 1, 2: 3}


def test_the_cli_refuses_resume_where_it_does_not_apply(tmp_path):
    import subprocess
    import sys

    cases = [(["node", "recorder", "--log", str(tmp_path / "a.mcap"), "--resume", str(tmp_path / "a.mcap")],
              "--resume is for the estimator, the planner and the driver"),
             (["node", "estimator", "--resume", str(tmp_path / "nosuch.mcap")], "no such log")]
    for args, want in cases:
        p = subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True, text=True, timeout=30)
        assert p.returncode == 2 and want in p.stderr and "Traceback" not in p.stderr, p.stderr


# ------------------------------------------------------------------ slow: real processes, kill -9
@pytest.mark.slow
@pytest.mark.parametrize("victim,hub_node", [("estimator", ""), ("planner", ""), ("driver", ""),
                                             ("estimator", "estimator")])
def test_a_node_killed_mid_mission_is_restarted_and_the_mission_finishes(tmp_path, victim, hub_node):
    """Every node a `visnav node` process around a hub (the test's bus, or the estimator listening as the
    README's plain deployment has it); the victim gets SIGKILL after the excursion's first step and is
    started again with the documented command plus `--resume LOG`: the mission finishes with both targets
    and the unfaulted graph (the scripted coincidences pin it), the others having waited."""
    from bench.node_processes import NodeProcesses

    d = NodeProcesses(tmp_path / "run", config_text="[service.recorder]\nflush_period_s = 0.1\n", hub_node=hub_node)
    try:
        d.start_all()
        deadline = time.monotonic() + 90
        while not any(ph == "excursion" and i.get("step") == 1 for _, ph, i in list(d.progress)):
            assert time.monotonic() < deadline and d.procs["planner"].poll() is None, d.stderr_tail("planner")
            time.sleep(0.02)
        d.kill(victim, signal.SIGKILL)
        assert d.procs[victim].returncode == -signal.SIGKILL
        d.start(victim, resume=True)
        assert d.wait_result(120), d.stderr_tail("planner", 6)
    finally:
        d.close()
    summary = json.loads(d.result_path.read_text())
    assert summary["targets"] == [1, 2] and summary["images_taken"] >= 5
    assert [(e["from"], e["to"], e["status"]) for e in summary["graph"]["edges"]] == [(1, 2, "ok")]
    assert _nodes_of(summary["graph"])[:, 1:3] == pytest.approx(np.array([[0.5, 0.0], [0.0, 0.5]]), abs=0.02)
    logged = read_run(d.log_path)
    declared = [lm.msg.measurement for lm in logged if lm.suffix == "meas/mission"
                and isinstance(lm.msg.measurement, PoseCoincidence)
                and lm.msg.measurement.to_key.kind is NodeKind.TARGET]
    assert sorted(str(c.to_key) for c in declared) == ["t1", "t2"]  # each target declared once
    assert sum(1 for lm in logged if lm.suffix == "meas/mission" and lm.msg.measurement.to_key == REFERENCE) == 2
    if victim == "estimator":  # the planner said what it waited for
        assert "waiting for the estimator" in (d.run_dir / "planner.0.stderr").read_text()


def test_report_replay_and_reoptimize_read_every_segment(scripted_log, tmp_path):
    """The run's log cut in two segments (a recorder restarted mid-mission): reoptimize sees every applied
    measurement and the last graph, replay sends every message, the render and the report read both."""
    from service.nodes.offline import reoptimize_log, replay_log

    log_path, _ = scripted_log
    logged = read_run(log_path)
    half = len(logged) // 2
    first = tmp_path / "run.mcap"
    _rewrite(log_path, first, lambda i, k, msg: i < half)
    _rewrite(log_path, segment_path(first, 1), lambda i, k, msg: i >= half)
    whole, split = reoptimize_log(log_path), reoptimize_log(first)
    only_first = reoptimize_log(_copy_first(first, tmp_path))
    assert split.n_measurements == whole.n_measurements > only_first.n_measurements
    assert split.online.to_dict() == whole.online.to_dict()
    with Bus("r1") as bus:
        assert replay_log(first, bus, speed=0) == len(logged)
    from service.live.log_report import report_from_log
    from service.live.render import render_log

    a, b = report_from_log(log_path, tmp_path / "a"), report_from_log(first, tmp_path / "b")
    assert b.n_messages == a.n_messages == len(read_log(log_path).records) and not b.truncated
    assert render_log(first, tmp_path / "b.png").stat().st_size > 0


def _copy_first(first: Path, tmp_path: Path) -> Path:
    """The first segment alone (a run whose later segments are not read)."""
    import shutil

    d = tmp_path / "alone"
    d.mkdir()
    shutil.copy(first, d / "run.mcap")
    return d / "run.mcap"
