"""Bus and nodes in one process: validation counters, fuzzing every topic, reliable delivery, barrier."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from service_samples import sample_messages

from factors import measurements as fm
from service import messages as m
from service.bus import Bus, build_zenoh_config
from service.config import BusSettings, ConfigError, ServiceConfig, config_from_dict, load_config
from service.nodes.runner import start_nodes

WAIT_S = 5.0


def wait_until(cond, timeout_s=WAIT_S):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if cond():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def bus():
    b = Bus("r1")
    yield b
    b.close()


def test_config_loader_defaults_and_errors(tmp_path):
    assert load_config(None) == ServiceConfig()
    p = tmp_path / "visnav.toml"
    p.write_text('robot_id = "r7"\n[bus]\nconnect = ["tcp/127.0.0.1:9000"]\n[sim]\nseed = 4\n')
    cfg = load_config(p)
    assert (cfg.robot_id, cfg.bus.connect, cfg.sim.seed) == ("r7", ("tcp/127.0.0.1:9000",), 4)
    with pytest.raises(ConfigError, match="sim.sede"):
        config_from_dict({"sim": {"sede": 1}})
    with pytest.raises(ConfigError, match="must be a number"):
        config_from_dict({"sim": {"seed": "x"}})
    build_zenoh_config(BusSettings(listen=("tcp/127.0.0.1:0",)))  # a valid Zenoh config


def test_zenoh_config_file_is_passed_through(tmp_path):
    """A Zenoh JSON5 file (routers, TLS, ACL in real deployments) opens the session; endpoints go on top."""
    f = tmp_path / "zenoh.json5"
    f.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } }, listen: { endpoints: [] } }')
    with Bus("r1", BusSettings(zenoh_config=str(f), listen=("tcp/127.0.0.1:0",))) as b:
        n = b.node("probe")
        assert "probe" in b.alive()
        n.close()
    from service.bus import BusError

    with pytest.raises(BusError, match="cannot read Zenoh config"):
        build_zenoh_config(BusSettings(zenoh_config=str(tmp_path / "missing.json5")))


def test_typed_round_trip_and_sequence_bookkeeping(bus):
    a, b = bus.node("driver"), bus.node("estimator")
    got = []
    b.subscribe("odometry", lambda k, x: got.append(x), m.Odometry)
    time.sleep(0.05)
    pub = a.publisher("odometry")
    odo = dict(command_id=1, from_index=0, beta_rad=0.1, dist_m=0.2, sigma_beta_rad=0.01, sigma_dist_m=0.01)
    sent = [pub.send(m.Odometry, **odo) for _ in range(3)]
    pub.put_raw(m.encode(sent[1]))  # a duplicate
    assert wait_until(lambda: len(got) == 3 and b.counters.duplicates == 1)
    assert got == sent
    assert bus.alive() >= {"driver", "estimator"}


def fuzz_payloads(valid: bytes, cls) -> list[bytes]:
    import dataclasses

    rng = np.random.default_rng(7)
    d = json.loads(valid)
    own = {f.name for f in dataclasses.fields(cls)}  # Foxglove's derived fields are ignored on decode
    bad = [rng.bytes(64), b"", b"null", b'{"schema": 5}', json.dumps({**d, "schema": "visnav.Nope.v1"}).encode(),
           b" " * (m.MAX_PAYLOAD_BYTES + 10)]
    for k, v in d.items():
        if k not in own:
            continue
        if isinstance(v, float):
            bad.append(json.dumps({**d, k: float("nan")}).encode())
            bad.append(json.dumps({**d, k: -1e308 * 10}).encode())
            if k.startswith("sigma"):
                bad.append(json.dumps({**d, k: -0.5}).encode())
        elif isinstance(v, int) and not isinstance(v, bool):
            bad.append(json.dumps({**d, k: -3}).encode())
        elif isinstance(v, str) and k != "schema":
            bad.append(json.dumps({**d, k: 12}).encode())
    bad.append(json.dumps({**d, "robot_id": "intruder"}).encode())
    return bad


def test_fuzz_every_topic_never_crashes_a_node_and_is_counted(tmp_path):
    """Random bytes, wrong schemas, NaN, negative sigmas, huge payloads on every topic into running nodes;
    afterwards the nodes still run a mission and the log holds no invalid payload."""
    cfg = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{"sim.world": "small"})
    bus = Bus("r1")
    try:
        nodes = start_nodes(bus, cfg, ("recorder", "driver", "estimator"), tmp_path / "run.mcap")
        fuzzer = bus.node("fuzzer")
        time.sleep(0.1)
        samples = {type(x): x for x in sample_messages()}
        sent = 0
        for spec in m.TOPICS:
            suffix = spec.suffix.replace("*", "fuzz")
            pub = fuzzer.publisher(suffix)
            for payload in fuzz_payloads(m.encode(samples[spec.message]), spec.message):
                pub.put_raw(payload)
                sent += 1
        all_nodes = [nodes.recorder.node, nodes.driver.node, nodes.estimator.node]
        assert wait_until(lambda: nodes.recorder.node.counters.rejected_total + nodes.recorder.node.counters.dropped
                          >= sent - 10, 20)
        for n in all_nodes:
            assert n.counters.handler_errors == 0, n.name
            assert n.counters.rejected_total > 0, n.name
        nodes.recorder.recorder.flush()
        from service.mcap_log import read_log

        logged = list(read_log(tmp_path / "run.mcap").messages())
        fuzz_logged = [(k, x) for k, x in logged if x.publisher == "test-000001"]
        assert not fuzz_logged, fuzz_logged  # nothing invalid reached the log
        # the nodes still work: a scripted mission over the same bus
        from service.nodes.planner import PlannerNode

        planner = PlannerNode(bus.node("planner"), timeout_s=10)
        out = planner.run("scripted")
        assert out["targets"] == [1, 2] and out["graph"].edge(1, 2).ok
    finally:
        nodes.close()


def test_closing_waits_until_the_log_holds_every_reliable_message_sent_in_this_process(tmp_path, monkeypatch):
    """`Nodes.close` finishes the log only after the recorder has written the last message each in-process
    publisher sent on a reliable topic, even when the recorder falls far behind: waiting for a quiet log lost
    a goto's result on a loaded machine."""
    from service.mcap_log import read_log
    from service.nodes.recorder import RecorderNode
    from service.nodes.runner import Nodes
    from service.recorder import McapRecorder

    write = McapRecorder.write_message

    def slow_write(self, key, msg, payload):
        if key.endswith("/goto/result"):
            time.sleep(0.4)  # longer than the quiet time the close also waits for
        write(self, key, msg, payload)

    monkeypatch.setattr(McapRecorder, "write_message", slow_write)
    bus = Bus("r1")
    nodes = Nodes(bus, recorder=RecorderNode(bus.node("recorder"), tmp_path / "run.mcap"))
    pub = bus.node("planner").publisher("goto/result")
    time.sleep(0.1)
    for i in range(6):
        pub.send(m.GotoResult, target_id=i, success=True, path=(1, i), reason="reached")
    nodes.close()
    got = [x.target_id for _, x in read_log(tmp_path / "run.mcap").messages("/goto/result")]
    assert got == list(range(6))


def test_estimator_barrier_orders_odometry_after_measurements(bus):
    """Odometry that overtakes the planner's measurements waits for them (deterministic iSAM2 order)."""
    from service.nodes.estimator import EstimatorNode

    est = EstimatorNode(bus.node("estimator"), publish_estimates=False)
    drv, pln = bus.node("driver"), bus.node("planner")
    time.sleep(0.05)
    meas, cmd, odo = pln.publisher("meas/mission"), pln.publisher("cmd"), drv.publisher("odometry")
    cov = np.diag([1e-6, 1e-6, 1e-7])
    # the driver's odometry arrives before the command and before the measurement the command follows
    odo.send(m.Odometry, command_id=1, from_index=0, beta_rad=0.0, dist_m=0.5, sigma_beta_rad=0.01, sigma_dist_m=0.01)
    time.sleep(0.1)
    assert est.applied == []
    meas.send(m.MeasurementMsg, pose_index=0, measurement=fm.PoseCoincidence(fm.robot(0), fm.REFERENCE, 0, 0, 0, cov))
    cmd.send(m.Command, command_id=1, kind=m.CommandKind.MOVE, dist_m=0.5, meas_seq=0)
    assert wait_until(lambda: len(est.applied) == 2)
    assert isinstance(est.applied[0], fm.PoseCoincidence) and isinstance(est.applied[1], fm.OdometryStep)
    # an estimate query with a barrier sees the odometry's node
    r = json.loads(bus.query("estimate", {"key": "x1", "publisher": pln.publisher_id, "seq": 0})[0])
    assert r["found"] and math.isclose(r["pose"][0], 0.5, abs_tol=1e-6)
    est.close()


def test_images_may_drop_but_drops_are_counted(bus):
    slow = bus.node("slow")
    seen = []

    def handler(k, x):
        time.sleep(0.02)
        seen.append(x.seq)

    slow.subscribe("camera/image", handler, m.CameraImage)
    time.sleep(0.05)
    pub = bus.node("driver").publisher("camera/image")
    img = sample_messages()[0]
    fields = {f: getattr(img, f) for f in ("camera_id", "pose_index", "command_id", "format", "width_px",
                                           "height_px", "data")}
    n = 60
    for _ in range(n):
        pub.send(m.CameraImage, **fields)
    # every image is either handled or counted as dropped (by this subscriber, or as a seq gap if the
    # publisher's DROP congestion control discarded it first)
    assert wait_until(lambda: len(seen) + max(slow.counters.dropped, slow.counters.missing) == n, 10)
    assert slow.counters.dropped > 0 and seen == sorted(seen)


def test_graph_query_parameters_accept_both_separators(bus):
    from service.nodes.estimator import EstimatorNode

    est = EstimatorNode(bus.node("estimator"))
    time.sleep(0.05)
    for sel in ("graph?from=1;to=2", "graph?from=1&to=2"):
        replies = list(bus.session.get(bus.key(sel), timeout=5.0))
        ans = json.loads(replies[0].ok.payload.to_bytes())
        assert ans["path"]["ok"] is False and "table" in ans, sel
    est.close()


# ------------------------------------------------------------------ hijack resistance
def _own_listeners() -> list:
    import os

    import psutil

    return [c.laddr for c in psutil.Process(os.getpid()).net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]


def test_the_embedded_default_opens_no_port():
    from service import cli

    before = _own_listeners()
    with Bus("r1"):
        assert _own_listeners() == before
    args = cli.build_parser().parse_args(["run", "--world", "small"])
    assert cli.make_config(args, default_listen=()).bus.listen == ()


def _fresh_estimator(bus):
    from service.nodes.estimator import EstimatorNode

    est = EstimatorNode(bus.node("estimator"), publish_estimates=False)
    time.sleep(0.05)
    return est


def _anchor(pln_meas):
    cov = np.diag([1e-6, 1e-6, 1e-7])
    pln_meas.send(m.MeasurementMsg, pose_index=0,
                  measurement=fm.PoseCoincidence(fm.robot(0), fm.REFERENCE, 0, 0, 0, cov))


def test_graph_queries_never_change_the_edge_sets(bus):
    est = _fresh_estimator(bus)
    est.connected = {(1, 2)}
    replies = list(bus.session.get(bus.key("graph?failed=1-2"), timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    err = json.loads(replies[0].err.payload.to_bytes())["error"]
    assert "unknown parameter(s) failed" in err and "never change the graph" in err
    assert est.connected == {(1, 2)} and est.failed == set()
    # the planner states edge sets by publishing on its status topic; a query then waits for it
    from service.nodes.estimator import EDGES_PHASE

    st = bus.node("planner").publisher("status/planner")
    st.send(m.NodeStatus, node="planner", state=m.NodeState.RUNNING, phase=EDGES_PHASE,
            info={"connected": "1-3", "failed": "2-3", "edges_seq": 0})
    json.loads(bus.query("graph", {"edges_seq": 0})[0])
    assert est.connected == {(1, 3)} and est.failed == {(2, 3)}
    est.close()


@pytest.mark.parametrize("selector,expect", [("estimate?key=x1;seq=abc", "seq='abc' is not an integer"),
                                             ("estimate?key=q7", "bad node key 'q7'"),
                                             ("estimate?relative=t1", "want two keys"),
                                             ("graph?from=a;to=2", "from='a' is not an integer")])
def test_unparsable_query_parameters_get_an_error_reply(bus, selector, expect):
    est = _fresh_estimator(bus)
    replies = list(bus.session.get(bus.key(selector), timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    assert expect in json.loads(replies[0].err.payload.to_bytes())["error"]
    assert est.node.counters.handler_errors == 0
    est.close()


def test_odometry_for_a_command_never_issued_is_refused_and_counted(bus, monkeypatch):
    from service.nodes import estimator as estmod

    monkeypatch.setattr(estmod, "BARRIER_TIMEOUT_S", 0.3)
    est = _fresh_estimator(bus)
    pln, drv, evil = bus.node("planner"), bus.node("driver"), bus.node("intruder")
    time.sleep(0.05)
    meas, cmd, odo, fake = (pln.publisher("meas/mission"), pln.publisher("cmd"), drv.publisher("odometry"),
                            evil.publisher("odometry"))
    _anchor(meas)
    step = dict(beta_rad=0.0, sigma_beta_rad=0.01, sigma_dist_m=0.01)
    fake.send(m.Odometry, command_id=77, from_index=0, dist_m=3.0, **step)  # no command 77 was issued
    assert wait_until(lambda: est.node.counters.rejected.get("unknown_command") == 1)
    cmd.send(m.Command, command_id=1, kind=m.CommandKind.MOVE, dist_m=0.5, meas_seq=0)
    odo.send(m.Odometry, command_id=1, from_index=0, dist_m=0.5, **step)
    assert wait_until(lambda: len(est.applied) == 2)
    fake.send(m.Odometry, command_id=1, from_index=1, dist_m=3.0, **step)  # replays an id already used
    assert wait_until(lambda: est.node.counters.rejected.get("reused_command") == 1)
    cov = np.diag([1e-6, 1e-6, 1e-7])
    evil.publisher("meas/evil").send(m.MeasurementMsg, pose_index=1,
                                     measurement=fm.PosePrior(fm.robot(1), 9.0, 9.0, 0.0, cov))
    assert wait_until(lambda: est.node.counters.rejected.get("unknown_source") == 1)
    time.sleep(0.5)
    assert [type(x).__name__ for x in est.applied] == ["PoseCoincidence", "OdometryStep"]
    assert math.isclose(est.est.pose(fm.robot(1))[0][0], 0.5, abs_tol=1e-6)
    est.close()


def test_a_second_driver_for_one_robot_id_is_refused():
    """Two systems with the same robot id joined over TCP: the second driver sees the first and refuses."""
    import socket

    from service.bus import DuplicateNodeError
    from service.nodes.driver import DriverNode, make_sim_robot

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    robot = make_sim_robot("small")
    with Bus("r1", BusSettings(listen=(ep,))) as a, Bus("r1", BusSettings(connect=(ep,))) as b:
        DriverNode(a.node("driver"), robot)
        time.sleep(0.3)
        with pytest.raises(DuplicateNodeError, match="another driver is already running for robot r1"):
            DriverNode(b.node("driver"), robot)
        with Bus("r2", BusSettings(connect=(ep,))) as c:  # another robot id is another robot
            DriverNode(c.node("driver"), robot)


def _free_endpoint() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _finished_summary(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def test_a_refused_start_finishes_the_log_and_closes_the_bus(tmp_path):
    """A second system's driver is refused while the nodes start: `run_all` and `start_nodes` both raise
    `DuplicateNodeError` with the recorder's log finished (summary and index) and their bus closed."""
    from service.bus import _OPEN, DuplicateNodeError
    from service.nodes.driver import DriverNode, make_sim_robot
    from service.nodes.runner import Nodes, run_all

    ep = _free_endpoint()
    cfg = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{"sim.world": "small", "bus.connect": [ep],
                                                                 "recorder.flush_period_s": 0.1})
    with Bus("r1", BusSettings(listen=(ep,))) as first:
        DriverNode(first.node("driver"), make_sim_robot("small"))
        time.sleep(0.3)
        before = set(_OPEN)
        with pytest.raises(DuplicateNodeError, match="another driver is already running for robot r1"):
            run_all(cfg, mission="scripted", run_dir=tmp_path / "run")
        assert _finished_summary(tmp_path / "run" / "run.mcap") is not None
        second = Bus("r1", cfg.bus)
        with pytest.raises(DuplicateNodeError):
            start_nodes(second, cfg, ("recorder", "estimator", "driver"), tmp_path / "nodes.mcap")
        assert _finished_summary(tmp_path / "nodes.mcap") is not None
        assert second.session.is_closed() and set(_OPEN) - before == set()
    third = Bus("r1")
    Nodes(third).close()  # nothing started: only the bus to close
    assert third.session.is_closed()


def test_a_back_end_failure_rebuilds_from_the_kept_measurements_and_goes_on(bus):
    """An injected degenerate update (iSAM2's IndeterminantLinearSystem arrives as RuntimeError) does not stop
    the node: it is refused and counted, the back end is rebuilt from the kept factors, later ones apply."""
    from factors.estimator import Estimator
    from service.nodes.estimator import EstimatorNode

    class Flaky(Estimator):
        transient_left = 1

        def add(self, meas):
            if isinstance(meas, fm.PosePrior) and meas.x_m == 42.0:
                raise RuntimeError("Indeterminant linear system detected while working near variable x1")
            if isinstance(meas, fm.PosePrior) and meas.x_m == 7.0 and Flaky.transient_left:
                Flaky.transient_left -= 1  # fails once: the retry on the rebuilt back end takes it
                raise RuntimeError("Indeterminant linear system detected while working near variable x0")
            return super().add(meas)

    est = EstimatorNode(bus.node("estimator"), estimator_factory=Flaky, publish_estimates=False)
    pln = bus.node("planner")
    time.sleep(0.05)
    meas = pln.publisher("meas/mission")
    cov = np.diag([1e-4, 1e-4, 1e-5])
    send = lambda x: meas.send(m.MeasurementMsg, pose_index=0, measurement=x)  # noqa: E731
    send(fm.PoseCoincidence(fm.robot(0), fm.REFERENCE, 0, 0, 0, cov))
    send(fm.PosePrior(fm.robot(0), 42.0, 0.0, 0.0, cov))  # the degenerate one
    send(fm.PoseCoincidence(fm.robot(0), fm.target(1), 0, 0, 0, cov))
    send(fm.PosePrior(fm.target(2), 7.0, 0.0, 0.0, cov))  # a transient failure
    assert wait_until(lambda: len(est.applied) == 3)
    assert est.node.counters.rejected.get("estimator_failed") == 1 and est.rebuilds == 3
    assert est.est.has(fm.target(1)) and abs(est.est.pose(fm.target(1))[0][0]) < 1e-6
    assert abs(est.est.pose(fm.target(2))[0][0] - 7.0) < 1e-6
    assert est.node.counters.handler_errors == 0
    est.close()


def test_planner_queries_retry_with_backoff_until_the_estimator_is_back(bus, caplog):
    import logging
    import threading

    from service.nodes.estimator import EstimatorNode
    from service.nodes.planner import BusMissionContext

    ctx = BusMissionContext.__new__(BusMissionContext)  # the query path only (no driver needed)
    ctx.node, ctx.timeout_s = bus.node("planner"), 0.3
    ctx._meas = ctx.node.publisher("meas/mission")
    ctx._k = 0  # at the start pose: no odometry to wait for
    box = {}
    later = threading.Timer(1.0, lambda: box.setdefault("est", EstimatorNode(bus.node("estimator"))))
    later.start()
    try:
        with caplog.at_level(logging.WARNING, logger="service.nodes.planner"):
            ans = ctx._ask("estimate", {"key": "r0"})
        assert ans["found"]
        waits = [r.getMessage() for r in caplog.records if r.getMessage().startswith("waiting for the estimator")]
        assert waits and waits[0].startswith("waiting for the estimator (estimate key=r0), try 1, ")
    finally:
        later.join()
        box["est"].close()


def test_a_lost_edge_statement_is_made_again_before_the_graph_is_read(bus, monkeypatch, caplog):
    """The estimator answers a graph query whose edge statement it never got after its wait (`barrier_met`
    false): the planner does not take that graph without the edge, it states the edges again and asks again."""
    import logging

    from service.nodes import estimator as estimator_mod
    from service.nodes.estimator import EstimatorNode
    from service.nodes.planner import BusMissionContext

    monkeypatch.setattr(estimator_mod, "QUERY_WAIT_S", 0.3)
    est = EstimatorNode(bus.node("estimator"))
    ctx = BusMissionContext.__new__(BusMissionContext)
    ctx.node, ctx.timeout_s = bus.node("planner"), 2.0
    ctx._meas = ctx.node.publisher("meas/mission")
    ctx._status = ctx.node.publisher("status/planner")
    ctx._k, ctx._edges_seq, ctx._edges_stated = 0, -1, None
    try:
        cov = np.diag([1e-6, 1e-6, 1e-7])
        for key in (fm.REFERENCE, fm.target(1), fm.target(2)):
            ctx.add(fm.PoseCoincidence(fm.robot(0), key, 0, 0, 0, cov))
        sent, stated = ctx._status.send, []

        def lose_the_first(cls, **fields):
            stated.append(fields["info"]["edges_seq"])
            return None if len(stated) == 1 else sent(cls, **fields)

        monkeypatch.setattr(ctx._status, "send", lose_the_first)
        with caplog.at_level(logging.WARNING, logger="service.nodes.planner"):
            g = ctx.target_graph({(1, 2)}, set())
        assert stated == [0, 1]
        assert [(e.from_id, e.to_id, e.ok) for e in g.edges] == [(1, 2, True)]
        assert any("before applying" in r.getMessage() for r in caplog.records)
    finally:
        est.close()


def test_planner_waits_for_the_estimator_a_bounded_time(bus, monkeypatch):
    from service.bus import BusError
    from service.nodes import planner
    from service.nodes.planner import BusMissionContext

    monkeypatch.setattr(planner, "WAIT_TOTAL_S", 1.0)
    ctx = BusMissionContext.__new__(BusMissionContext)
    ctx.node, ctx.timeout_s = bus.node("planner"), 0.3
    ctx._meas = ctx.node.publisher("meas/mission")
    ctx._k = 0
    t0 = time.monotonic()
    with pytest.raises(BusError, match=r"no estimator answered estimate \(key=r0\) within 1 s"):
        ctx._ask("estimate", {"key": "r0"})
    assert 1.0 <= time.monotonic() - t0 < 4.0


def test_the_driver_obeys_only_the_planner_that_claimed_the_robot(bus):
    from service.nodes.driver import DriverNode, make_sim_robot
    from service.nodes.planner import PlannerNode

    drv = DriverNode(bus.node("driver"), make_sim_robot("small"))
    time.sleep(0.05)
    evil = bus.node("intruder").publisher("cmd")
    for kind in (m.CommandKind.ROTATE, m.CommandKind.RELOCATE):
        evil.send(m.Command, command_id=5, kind=kind, beta_rad=1.0, x_m=1.0, y_m=1.0)
    assert wait_until(lambda: drv.node.counters.rejected.get("unknown_commander") == 2)
    assert drv.pose_index == 0
    planner = PlannerNode(bus.node("planner"), timeout_s=10, wait_for=("driver",))
    planner.ctx.move(0.3, 0.0)  # the claimed planner is obeyed
    assert drv.pose_index == 1


def test_a_driver_that_appears_later_with_an_older_claim_stops_the_newer_one():
    """The link comes up after both claimed (zenoh.open does not wait for it): the newer driver sees the
    older claim arrive, records the conflict and stops taking commands."""
    import socket

    from service.nodes.driver import DriverNode, make_sim_robot

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    with Bus("r1", BusSettings(connect=(ep,))) as b:
        newer = DriverNode(b.node("driver"), make_sim_robot("small"))  # nobody there yet: the claim holds
        stopped = []
        newer.node.on_conflict = stopped.append
        with Bus("r1", BusSettings(listen=(ep,))) as a:
            older = a.session.liveliness().declare_token(a.key("alive/driver/1-driver-older"))
            assert wait_until(lambda: stopped != [], 10)
            assert "another driver (driver-older) for robot r1 was here first" in newer.node.conflict
            older.undeclare()


def test_a_goto_query_with_a_bad_seed_gets_an_error_reply(bus):
    from service.nodes.planner import PlannerNode

    class NoSetup(PlannerNode):  # the queryable only: no driver, no estimator
        def __init__(self, node):
            from service.messages import GOTO_QUERYABLE

            self.node = node
            node.queryable(GOTO_QUERYABLE, self._on_goto)

    NoSetup(bus.node("planner"))
    time.sleep(0.05)
    replies = list(bus.session.get(bus.key("goto?target=2;seed=abc"), timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None
    assert "integer seed" in json.loads(replies[0].err.payload.to_bytes())["error"]


def test_odometry_from_anyone_but_the_claimed_driver_is_refused(bus, monkeypatch):
    """An intruder that sniffs a real command id and answers before the driver does is refused."""
    from service.nodes import estimator as estmod
    from service.nodes.driver import DriverNode, make_sim_robot

    monkeypatch.setattr(estmod, "BARRIER_TIMEOUT_S", 0.3)
    est = _fresh_estimator(bus)
    drv = DriverNode(bus.node("driver"), make_sim_robot("small"))
    pln, evil = bus.node("planner"), bus.node("intruder")
    assert wait_until(lambda: len(est.node.bus.instances("driver")) == 1)  # the driver's claim is visible
    _anchor(pln.publisher("meas/mission"))
    pln.publisher("cmd").send(m.Command, command_id=1, kind=m.CommandKind.MOVE, dist_m=0.5, meas_seq=0)
    evil.publisher("odometry").send(m.Odometry, command_id=1, from_index=0, beta_rad=0.0, dist_m=3.0,
                                    sigma_beta_rad=0.01, sigma_dist_m=0.01)
    assert wait_until(lambda: est.node.counters.rejected.get("unknown_driver") == 1)
    assert drv.pose_index == 0 and [type(x).__name__ for x in est.applied] == ["PoseCoincidence"]
    est.close()


def test_odometry_accepted_before_any_driver_claimed_is_looked_up_again(bus, monkeypatch):
    """Odometry from anyone counts while no driver has claimed the robot id (a replay has none), but only
    until one does: an acceptance made then is no lasting pass for its publisher."""
    from service.nodes import estimator as estmod

    monkeypatch.setattr(estmod, "RECHECK_S", 0.2)
    est = _fresh_estimator(bus)
    early = "intruder-" + "e" * 6
    assert est._driver_ok(early), "nobody has claimed the driver role yet"
    drv = bus.node("driver")
    drv.claim()
    assert wait_until(lambda: len(est.node.bus.instances("driver")) == 1)
    assert est._driver_ok(early), "within RECHECK_S the earlier answer stands"
    time.sleep(0.25)
    assert not est._driver_ok(early)
    assert est._driver_ok(drv.publisher_id)
    time.sleep(0.25)
    assert est._driver_ok(drv.publisher_id) and not est._driver_ok(early)
    drv.close()
    est.close()
