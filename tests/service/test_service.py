"""The service end to end: one process vs one process per node, graph queries during a run, resume,
re-optimisation of finished and truncated logs (scripted excursion: seconds, not minutes)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from service.config import ServiceConfig
from service.mcap_log import read_log
from service.nodes.offline import reoptimize_log
from service.nodes.runner import run_all, run_multiprocess

SAME_GRAPH_TOL = 1e-9
"""Two runs of the same seed apply the same measurements in the same order: equal up to float printing."""
REOPT_SIGMA_TOL = 1.0
"""Batch LM vs the online iSAM2 graph: every target coordinate within one stated (marginal) sigma."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cfg(tmp_path: Path, **bus) -> ServiceConfig:
    cfg = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{"recorder.flush_period_s": 0.1,
                                                                 "sim.world": "small"})
    return cfg.with_overrides(**{f"bus.{k}": v for k, v in bus.items()})


def _graph_arrays(g: dict) -> np.ndarray:
    rows = [[n["target_id"], n["x_m"], n["y_m"], n["theta_rad"], *np.ravel(n["covariance"])] for n in g["nodes"]]
    rows += [[e["from"], e["to"], e["dist_m"] or 0.0, e["angle1_rad"] or 0.0, e["angle2_rad"] or 0.0] + [0.0] * 8
             for e in g["edges"]]
    return np.asarray(rows, float)


@pytest.fixture(scope="module")
def single_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("single")
    return run_all(_cfg(tmp), mission="scripted", run_dir=tmp / "run")


@pytest.mark.slow
def test_two_processes_over_tcp_give_the_single_process_graph(single_run, tmp_path):
    hub = f"tcp/127.0.0.1:{free_port()}"
    mp_summary = run_multiprocess(_cfg(tmp_path), mission="scripted", hub=hub, run_dir=tmp_path / "mp", timeout_s=60)
    a, b = _graph_arrays(single_run.summary["graph"]), _graph_arrays(mp_summary["graph"])
    assert a.shape == b.shape and a.shape[0] == 3  # two targets, one edge
    np.testing.assert_allclose(a, b, atol=SAME_GRAPH_TOL)
    # the multi-process log holds the same applied measurements
    la = [m for _, m in read_log(single_run.log_path).messages("/estimator/applied")]
    lb = [m for _, m in read_log(mp_summary["log"]).messages("/estimator/applied")]
    assert [x.measurement for x in la] == [x.measurement for x in lb]


def test_logged_equals_published_for_reliable_topics(single_run):
    counts = read_log(single_run.log_path).counts()
    bus = single_run.summary["bus"]
    assert bus["recorder"]["rejected_total"] == 0 and bus["recorder"]["dropped"] == 0
    assert counts["visnav/r1/cmd"] == counts["visnav/r1/odometry"] + counts["visnav/r1/camera/capture"]
    assert counts["visnav/r1/estimator/applied"] == counts["visnav/r1/meas/mission"] + counts["visnav/r1/odometry"]


def test_reoptimize_reproduces_the_online_graph(single_run):
    r = reoptimize_log(single_run.log_path)
    assert not r.truncated and r.online is not None
    assert r.max_target_shift_sigma() < REOPT_SIGMA_TOL
    assert [n.target_id for n in r.batch.nodes] == [n.target_id for n in r.online.nodes]


@pytest.mark.parametrize("seed", range(6))
def test_truncated_log_still_reoptimizes(single_run, tmp_path, seed):
    """Cut the finished log at a random byte: what survives re-optimises, and the batch graph holds exactly the
    targets that the surviving measurements reach."""
    from factors.measurements import NodeKind
    from service.nodes.offline import applied_measurements

    data = Path(single_run.log_path).read_bytes()
    n_all = len(list(read_log(single_run.log_path).messages("/estimator/applied")))
    cut = int(np.random.default_rng(seed).integers(1, len(data) - 1))
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:cut])
    kept = read_log(p)
    if not applied_measurements(kept):  # cut before the first complete chunk with a measurement: a clear error
        with pytest.raises(ValueError, match="no applied measurements"):
            reoptimize_log(p)
        return
    r = reoptimize_log(p)
    assert r.truncated and 0 < r.n_measurements <= n_all
    reached = {k.index for m in applied_measurements(kept) for k in (getattr(m, "from_key", None),
                                                                      getattr(m, "to_key", None))
               if k is not None and k.kind is NodeKind.TARGET}
    assert {n.target_id for n in r.batch.nodes} == reached


def _rechunked(src: Path, dst: Path, chunk_size: int = 4096) -> Path:
    """`src` rewritten with small chunks, so its measurements span many chunks whatever the run's timing."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        w = Writer(f_out, chunk_size=chunk_size, compression=CompressionType.NONE)
        w.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in make_reader(f_in).iter_messages():
            if channel.id not in channels:
                if schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas[schema.id], channel.metadata)
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return dst


def test_reoptimize_skips_and_reports_a_chunk_whose_crc_does_not_match(single_run, tmp_path):
    log = _rechunked(Path(single_run.log_path), tmp_path / "small_chunks.mcap")
    data = bytearray(log.read_bytes())
    n_all = reoptimize_log(log).n_measurements
    import struct

    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]  # the footer's first field
    at = data.rindex(b'"measurement"', 0, summary_start)  # inside the last chunk holding a measurement
    data[at + 1] ^= 0x20
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(data))
    r = reoptimize_log(p)
    assert len(r.bad_chunks) == 1 and "CRC" in r.bad_chunks[0], r.bad_chunks
    assert 0 < r.n_measurements < n_all
    proc = subprocess.run([sys.executable, "-m", "service.cli", "reoptimize", str(p)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert [ln for ln in proc.stderr.splitlines() if ln.startswith("visnav reoptimize: skipped chunk")]


def test_estimator_resumes_from_its_log_with_the_same_graph(single_run):
    from service.bus import Bus
    from service.nodes.estimator import EstimatorNode

    with Bus("r1") as bus:
        est = EstimatorNode(bus.node("estimator"), resume_log=str(single_run.log_path))
        g = est.current_graph().to_dict()
        est.close()
    np.testing.assert_allclose(_graph_arrays(g), _graph_arrays(single_run.summary["graph"]), atol=SAME_GRAPH_TOL)


@pytest.mark.slow
def test_visnav_graph_answers_while_a_run_is_going(tmp_path):
    """The mission is held mid-excursion (after target 1, before target 2) while `visnav graph` asks."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = _cfg(tmp_path, listen=[ep])
    held, release, done = threading.Event(), threading.Event(), threading.Event()
    box = {}

    def hold(phase, info):
        if phase == "excursion" and info.get("step") == 1:
            held.set()
            release.wait(60)

    def run():
        box["out"] = run_all(cfg, mission="scripted", run_dir=tmp_path / "run", keep_open=True, on_progress=hold)
        done.set()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        assert held.wait(60)
        proc = subprocess.run([sys.executable, "-m", "service.cli", "graph", "--connect", ep, "--json",
                               "--timeout", "20"], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr[-2000:]
        ans = json.loads(proc.stdout)
        assert [n["target_id"] for n in ans["graph"]["nodes"]] == [1]  # mid-run: only target 1 so far
        release.set()
        assert done.wait(60)
        # after the mission the service keeps answering: the full graph, and a path
        proc = subprocess.run([sys.executable, "-m", "service.cli", "graph", "--connect", ep, "--from", "1", "--to",
                               "2"], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "1→2" in proc.stdout and "path 1 -> 2" in proc.stdout
        proc = subprocess.run([sys.executable, "-m", "service.cli", "graph", "--connect", ep, "--from", "1", "--to",
                               "99"], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 1 and proc.stderr.startswith("no path 1 -> 99"), proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr
    finally:
        release.set()
        done.wait(60)
        if "out" in box and box["out"].nodes is not None:
            box["out"].nodes.close()


def test_goto_request_reaches_the_planner_and_answers(tmp_path, monkeypatch, capsys):
    """`visnav goto ID` over the bus: the planner runs navigation (stubbed here: the real one is exercised
    by `visnav run --nav-trials`) on the live graph and answers success, path and final pose."""
    import service.mission.mission as mission
    from service import cli

    seen = {}

    def fake_navigate_to(ctx, graph, target_id, room=None, seed=0, **kw):
        seen["targets"] = [n.target_id for n in graph.nodes]
        ctx.move(0.1, 0.0)  # it drives the robot through the bus
        return mission.NavResult(success=True, reason="reached", goal_id=target_id, start_id=1,
                                 path=(1, target_id), final_pose=(0.1, 0.2, 0.3), final_cov=np.eye(3) * 1e-4,
                                 images=0, travel_m=0.0, random_moves=0)

    monkeypatch.setattr(mission, "navigate_to", fake_navigate_to)
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = run_all(_cfg(tmp_path, listen=[ep]), mission="scripted", run_dir=tmp_path / "run", keep_open=True)
    try:
        rc = cli.main(["goto", "2", "--connect", ep, "--timeout", "30"])
        ans = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert rc == 0 and ans["success"] and ans["path"] == [1, 2] and ans["final_pose"] == [0.1, 0.2, 0.3]
        assert seen["targets"] == [1, 2]
    finally:
        out.nodes.close()
    results = [m for _, m in read_log(out.log_path).messages("/goto/result")]
    assert len(results) == 1 and results[0].success


def test_replay_into_a_fresh_estimator_rebuilds_the_graph(single_run):
    """`visnav replay`: the logged odometry, commands and measurements, republished as fast as possible,
    give a fresh estimator node the graph of the original run (the barriers fix the order)."""
    from service.bus import Bus
    from service.nodes.estimator import EstimatorNode
    from service.nodes.offline import replay_log

    with Bus("r1") as bus:
        est = EstimatorNode(bus.node("estimator"), publish_estimates=False)
        time.sleep(0.1)
        n = replay_log(single_run.log_path, bus, speed=0)
        assert n == len(read_log(single_run.log_path).records)
        n_applied = len([1 for _ in read_log(single_run.log_path).messages("/estimator/applied")])
        t0 = time.monotonic()
        while len(est.applied) < n_applied and time.monotonic() - t0 < 10:
            time.sleep(0.02)
        est.node.drain()
        g = est.current_graph()
        est.close()
    from factors.graph import TargetGraph

    orig = TargetGraph.from_dict(single_run.summary["graph"])
    for node in orig.nodes:
        mine = g.node(node.target_id)
        np.testing.assert_allclose([mine.x_m, mine.y_m, mine.theta_rad], [node.x_m, node.y_m, node.theta_rad],
                                   atol=SAME_GRAPH_TOL)


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_spawned_planner_stops_mid_mission_on_a_signal(tmp_path, sig, code):
    """A planner spawned as its own process (`spawn_node`) gets SIGINT/SIGTERM during its mission: it exits
    130/143 within seconds without writing a mission summary, and the recorder's log is finished."""
    from service.nodes.runner import spawn_node

    hub = f"tcp/127.0.0.1:{free_port()}"
    cfg = _cfg(tmp_path)

    def cfg_for(name: str) -> ServiceConfig:
        if name == "estimator":
            return cfg.with_overrides(**{"bus.listen": [hub], "bus.connect": []})
        return cfg.with_overrides(**{"bus.listen": ["tcp/127.0.0.1:0"], "bus.connect": [hub]})

    log_path, result = tmp_path / "run.mcap", tmp_path / "planner.json"
    procs = {}
    try:
        for name in ("estimator", "recorder", "driver"):
            procs[name] = spawn_node(name, cfg_for(name), log_path=str(log_path) if name == "recorder" else None)
        for name, (p, ready, _) in procs.items():
            assert ready.wait(60), f"{name} exit code {p.exitcode}"
        time.sleep(0.3)
        procs["planner"] = spawn_node("planner", cfg_for("planner"), mission="full", result_path=str(result))
        planner, ready, _ = procs["planner"]
        assert ready.wait(60), f"planner exit code {planner.exitcode}"
        time.sleep(3.0)  # into the mission (the full mission on the small world takes far longer)
        assert planner.is_alive() and not result.exists()
        t0 = time.monotonic()
        os.kill(planner.pid, sig)
        planner.join(10)
        assert time.monotonic() - t0 < 10.0 and planner.exitcode == code
        assert not result.exists()
    finally:
        for name in ("planner", "driver", "estimator", "recorder"):
            if name in procs:
                p, _, stop = procs[name]
                stop.set()
                p.join(10)
                if p.is_alive():
                    p.terminate()
                    p.join(5)
    assert procs["recorder"][0].exitcode == 0
    with open(log_path, "rb") as f:
        from mcap.reader import make_reader

        assert make_reader(f).get_summary() is not None
