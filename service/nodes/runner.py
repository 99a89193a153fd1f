"""Composing nodes: all in one process (`run_all`) or one node per process (`node_main`, `spawn_node`).

The same node classes run either way; only the Zenoh session differs (one
shared session in-process, one per process joined over tcp/127.0.0.1 or
whatever `--listen`/`--connect`/`--zenoh-config` say). Child processes use the
spawn start method (GOTCHAS: a forked child of a process holding a Zenoh
session hangs).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import multiprocessing as mp
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.bus import Bus
from service.config import ServiceConfig, config_from_dict
from service.messages import ImageFormat, TruthPose

log = logging.getLogger(__name__)

NODE_NAMES = ("recorder", "driver", "estimator", "planner")


def run_dir_for(config: ServiceConfig, label: str = "") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    name = f"{stamp}-{Path(config.sim.world).stem}-s{config.sim.seed}{('-' + label) if label else ''}"
    return Path(config.log_dir) / name


def config_to_dict(config: ServiceConfig) -> dict:
    return dataclasses.asdict(config)


@dataclass
class Nodes:
    """The nodes started in this process (any may be None: not asked for, or start-up stopped before it)."""

    bus: Bus
    recorder: Any = None
    driver: Any = None
    estimator: Any = None
    planner: Any = None
    robot: Any = None
    truth: list = field(default_factory=list)
    reference_truth: tuple | None = None

    def close(self) -> None:
        """Stop what started, finish the recorder's log, close the bus: also after a partial start (a node
        whose constructor raised is None here; its bus node closes with the bus). The log and the bus are
        closed even when stopping the estimator raises; that error is raised after."""
        try:
            if self.estimator is not None:
                self.estimator.close()
        finally:
            try:
                if self.recorder is not None:
                    _until_logged(self.recorder, self.bus.sent_reliable(exclude=self.recorder.node))
                    _until_quiet(self.recorder)  # other processes' last messages
                    self.recorder.close()
            finally:
                self.bus.close()


def _until_logged(recorder: Any, sent: dict[tuple[str, str], int], max_s: float = 5.0) -> None:
    """Wait (at most `max_s`) until the recorder has logged every reliable message this process's nodes
    sent: a goto's result published just before shutdown was lost on a loaded machine."""
    t0 = time.monotonic()
    while (missing := recorder.not_logged(sent)) and time.monotonic() - t0 < max_s:
        time.sleep(0.02)
    if missing:
        log.warning("the log is finished without the last message on %d topic(s) sent in this process: %s",
                    len(missing), ", ".join(key for key, _ in missing[:5]))


def _until_quiet(recorder: Any, quiet_s: float = 0.3, max_s: float = 3.0) -> None:
    """Wait until the recorder has logged nothing new for `quiet_s` (at most `max_s`): the last messages of
    nodes in other processes, whose sequence numbers this process does not know."""
    t0 = last_change = time.monotonic()
    seen = sum(recorder.logged.values())
    while time.monotonic() - t0 < max_s and time.monotonic() - last_change < quiet_s:
        time.sleep(0.05)
        now = sum(recorder.logged.values())
        if now != seen:
            seen, last_change = now, time.monotonic()


def start_nodes(bus: Bus, config: ServiceConfig, names: tuple[str, ...], log_path: Path | None = None,
                resume_log: str | None = None, robot: Any = None,
                on_progress: Callable[[str, dict], None] | None = None, collect_truth: bool = False,
                layers: Any = None, into: Nodes | None = None, stored_map: Any = None) -> Nodes:
    """Start `names` (subset of NODE_NAMES; the planner last, it waits for the driver and the estimator).
    `stored_map`: a `service.map_store.StoredMap` the estimator and the planner serve from their start
    (`visnav serve --map`, `service.map_service`).
    `into`: fill the caller's `Nodes` (its `close` in the caller's `finally` then also covers a start-up
    that raised part way); without it, a start-up that raises closes what had started (and `bus`)."""
    unknown = set(names) - set(NODE_NAMES)
    if unknown:
        raise ValueError(f"unknown node(s) {sorted(unknown)}; known: {', '.join(NODE_NAMES)}")
    if into is not None:
        return _start(into, config, names, log_path, resume_log, robot, on_progress, collect_truth, layers, stored_map)
    nodes = Nodes(bus)
    try:
        return _start(nodes, config, names, log_path, resume_log, robot, on_progress, collect_truth, layers,
                      stored_map)
    except BaseException:
        nodes.close()
        raise


def _start(nodes: Nodes, config: ServiceConfig, names: tuple[str, ...], log_path: Path | None,
           resume_log: str | None, robot: Any, on_progress: Callable[[str, dict], None] | None,
           collect_truth: bool, layers: Any, stored_map: Any = None) -> Nodes:
    from service.nodes.driver import DriverNode, make_sim_robot
    from service.nodes.estimator import EstimatorNode
    from service.nodes.planner import PlannerNode
    from service.nodes.recorder import RecorderNode

    bus = nodes.bus
    held_map = None
    if stored_map is not None:
        from service.map_service import map_landmarks, map_priors

        held_map = (stored_map.graph, map_priors(stored_map))
    if collect_truth:
        ev = bus.node("evaluation")
        ev.subscribe("truth/pose", lambda k, m: nodes.truth.append((m.x_m, m.y_m, m.theta_rad)), TruthPose)
    if "recorder" in names:
        path = log_path or (run_dir_for(config) / "run.mcap")
        nodes.recorder = RecorderNode(bus.node("recorder"), path, config.recorder.flush_period_s,
                                      config.recorder.chunk_size_bytes,
                                      metadata={"config": json.dumps(config_to_dict(config))})
        time.sleep(0.05)
    if "estimator" in names:
        nodes.estimator = EstimatorNode(bus.node("estimator"), estimator_factory=_estimator_factory(layers),
                                        resume_log=resume_log, held_map=held_map)
    if "driver" in names:
        nodes.robot = robot or make_sim_robot(config.sim.world, config.sim.camera, config.sim.seed)
        nodes.driver = DriverNode(bus.node("driver"), nodes.robot,
                                  image_format=ImageFormat(config.planner.image_format),
                                  jpeg_quality=config.planner.jpeg_quality, resume_log=resume_log)
    if "planner" in names:
        # the keyframes' features (seconds) after the estimator is up: `graph` answers meanwhile
        planner_map = (stored_map, map_landmarks(stored_map)) if stored_map is not None else None
        nodes.planner = PlannerNode(bus.node("planner"), config.planner.reply_timeout_s, on_progress,
                                    calibrate_tilt=config.planner.calibrate_tilt,
                                    camera_calibration=config.planner.camera_calibration, resume_log=resume_log,
                                    stored_map=planner_map)
    return nodes


def _wait_for_signal(stop: threading.Event | None = None) -> None:
    ev = stop or threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, lambda *_: ev.set())
        except ValueError:  # not the main thread
            pass
    while not ev.wait(0.2):
        pass


def serve_until_signal(nodes, setup: Callable[[Any], None], stop: threading.Event | None = None) -> int:
    """Run `setup(interrupts)` under `interrupt_on_signals` (a signal meanwhile raises `MissionInterrupted`
    with the nodes closed and the log finished), then serve until SIGINT/SIGTERM or `stop`; returns 0."""
    from service.signals import interrupt_on_signals

    serving = False
    with interrupt_on_signals() as interrupts:
        try:
            setup(interrupts)
            serving = True
        finally:
            if not serving:  # still inside the block: a second signal cannot cut the log's finish short
                nodes.close()
    try:
        _wait_for_signal(stop)
    finally:
        nodes.close()
    return 0


def node_main(name: str, config_dict: dict, log_path: str | None = None, resume_log: str | None = None,
              mission: str = "none", ready: Any = None, stop: Any = None, result_path: str | None = None,
              layers: Any = None) -> int:
    """Run one node in this process until SIGINT/SIGTERM (or `stop` is set). The planner runs `mission`
    ("full", "scripted" or "none") first, writes a summary to `result_path`, then serves `goto`.
    A signal during start-up or the mission raises `service.signals.MissionInterrupted` (the nodes closed,
    the log finished); once serving, a signal ends the node normally (returns 0)."""
    from service.log_segments import next_segment

    config = config_from_dict(config_dict) if isinstance(config_dict, dict) else config_dict
    if name == "recorder" and log_path:  # a restarted recorder starts a new segment, never overwrites
        log_path = str(next_segment(log_path))
    nodes = Nodes(Bus(config.robot_id, config.bus))

    def setup(interrupts) -> None:
        start_nodes(nodes.bus, config, (name,), Path(log_path) if log_path else None, resume_log,
                    layers=layers, into=nodes)
        interrupts.check()  # a signal that came while the node was starting
        if ready is not None:
            ready.set()
        if name == "planner" and mission != "none":
            result = nodes.planner.run(mission, _mission_config(config, layers))
            if result_path:
                Path(result_path).write_text(json.dumps(mission_summary(result), indent=2))

    return serve_until_signal(nodes, setup, stop)


def _spawned_main(name: str, config_dict: dict, **kwargs: Any) -> None:
    """`node_main` as a child's target: a signal during the mission ends the child with 128 + signal
    number (130 for SIGINT, 143 for SIGTERM), like `visnav node`."""
    from service.signals import MissionInterrupted

    try:
        code = node_main(name, config_dict, **kwargs)
    except MissionInterrupted as e:
        log.warning("node %s: %s: stopped", name, e.signal_name)
        code = e.exit_code
    raise SystemExit(code)


def spawn_node(name: str, config: ServiceConfig, **kwargs: Any) -> tuple[mp.Process, Any, Any]:
    """Start `node_main(name, ...)` in a spawned child; returns (process, ready event, stop event)."""
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    p = ctx.Process(target=_spawned_main, name=f"visnav-{name}", args=(name, config_to_dict(config)),
                    kwargs={**kwargs, "ready": ready, "stop": stop}, daemon=False)
    p.start()
    return p, ready, stop


def mission_summary(result: Any) -> dict:
    """A JSON summary of a mission result (scripted dict or `MissionResult`) with the graph JSON."""
    if isinstance(result, dict):
        g = result.get("graph")
        return {"targets": result.get("targets"), "images_taken": result.get("images_taken"),
                "travel_m": result.get("travel_m"), "graph": g.to_dict() if g is not None else None}
    g = getattr(result, "graph", None)
    return {"ok": bool(result.ok), "reason": result.reason, "targets": list(result.targets_found),
            "images_taken": int(result.images_taken), "travel_m": float(result.travel_m),
            "graph": g.to_dict() if g is not None else None}


@dataclass
class RunOutcome:
    run_dir: Path
    log_path: Path
    result: Any
    summary: dict
    metrics: dict
    nodes: Nodes | None = None


def run_all(config: ServiceConfig, mission: str = "full", nav_trials: int = 0, run_dir: Path | None = None,
            on_progress: Callable[[str, dict], None] | None = None, serve: bool = False, keep_open: bool = False,
            report: bool = True, live: Any = None,
            on_nodes: Callable[[Nodes], None] | None = None, layers: Any = None) -> RunOutcome:
    """`visnav run`: every node in this process on one embedded session; mission, optional navigation
    trials (the robot relocated to random free poses: evaluation only), report, then (serve) keep serving
    the graph and goto requests until SIGINT. The vision runs in the planner (its mission thread).
    `live`: a `service.live.server.LiveServer` that gets every bus message and the room map;
    `on_nodes(nodes)`: called once the nodes are up (the progress display polls the planner's counters).
    However it ends (a start-up error such as `DuplicateNodeError`, a failed or interrupted mission) the
    nodes are closed and the log finished; `keep_open` keeps them open only after a run that completed."""
    run_dir = Path(run_dir or run_dir_for(config))
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    nodes = Nodes(Bus(config.robot_id, config.bus))
    completed = False
    try:
        start_nodes(nodes.bus, config, NODE_NAMES, run_dir / "run.mcap", on_progress=on_progress,
                    collect_truth=True, layers=layers, into=nodes)
        if live is not None:
            live.attach(nodes.bus.node("live"))
        if on_nodes is not None:
            on_nodes(nodes)
        nodes.planner.ctx.on_map = lambda room, cov: publish_room_map(nodes, room, cov, live)
        if nodes.planner.levels_camera:
            nodes.planner.calibrate()
        # evaluation only: the reference is anchored where the mission starts, after any calibration turns
        nodes.reference_truth = tuple(float(v) for v in nodes.robot.true_pose)
        result = nodes.planner.run(mission, _mission_config(config, layers))
        if getattr(result, "room", None) is not None:
            publish_room_map(nodes, result.room, result.coverage_xy_fraction, live)
        map_path = None
        if mission == "full":  # the mission's map, before the navigation trials add their measurements
            from service.map_service import store_mission_map

            map_path = store_mission_map(run_dir, nodes, result, config)
        nav = _nav_trials(nodes, config, nav_trials) if nav_trials and mission == "full" else []
        wall_s = time.perf_counter() - t0
        summary = mission_summary(result)
        metrics: dict = {}
        if mission == "full" and report:
            metrics = _write_report(run_dir, nodes, result, nav, wall_s, config)
        summary["metrics"] = metrics
        summary["log"] = str(run_dir / "run.mcap")
        summary["map"] = str(map_path) if map_path is not None else None
        summary["bus"] = {n: getattr(nodes, n).node.counters.as_dict() for n in NODE_NAMES
                          if getattr(nodes, n) is not None}
        (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        if serve:
            log.info("serving graph and goto on robot %s until interrupted", config.robot_id)
            _wait_for_signal()
        completed = True
    finally:
        if not (keep_open and completed):
            nodes.close()
    return RunOutcome(run_dir, run_dir / "run.mcap", result, summary, metrics, nodes if keep_open else None)


def publish_room_map(nodes: Nodes, room: Any, coverage_xy_fraction: Any, live: Any = None) -> None:
    """The room map and coverage as a `foxglove.Grid` (`map/room_grid`) and its walls as a
    `foxglove.SceneUpdate` (`map/room_walls`): into the run's log and on the live server, each time the
    mission reports a change (a scan, a coverage stop) and once more at its end."""
    from service.live.scene import GRID_SCHEMA, SCENE_SCHEMA, grid_message, schema_bytes, walls_scene

    stamp = time.time_ns()
    msgs = [("map/room_grid", GRID_SCHEMA, grid_message(room, coverage_xy_fraction, stamp)),
            ("map/room_walls", SCENE_SCHEMA, walls_scene(room.walls, stamp))]
    for suffix, schema, msg in msgs:
        payload = json.dumps(msg, separators=(",", ":")).encode()
        if nodes.recorder is not None:
            nodes.recorder.recorder.write_json(nodes.bus.key(suffix), schema, schema_bytes(schema), payload, stamp)
        if live is not None:
            live.publish_json(suffix, schema, msg, stamp)


def _estimator_factory(layers: Any = None) -> Callable[[], Any]:
    """The back end for the estimator node: `[estimator]` of the file (`VisnavConfig.estimator`) if given."""
    from factors.estimator import Estimator

    est_config = getattr(layers, "estimator", None)
    return lambda: Estimator(est_config)


def _mission_config(config: ServiceConfig, layers: Any = None):
    """`MissionConfig` for this run: the file's sections (`service.visnav_config.VisnavConfig`) if given."""
    from service.visnav_config import VisnavConfig, mission_config

    return mission_config(layers or VisnavConfig(), config.sim.seed)


def _free_pose(robot: Any, rng) -> tuple[float, float, float]:
    """A random pose with clearance in the simulator's world (evaluation only)."""
    w = robot.world
    segs = w.wall_segments()

    pts = np.asarray(segs, float).reshape(-1, 2)
    lo, hi = pts.min(0) + 0.5, pts.max(0) - 0.5
    for _ in range(500):
        x, y = rng.uniform(lo, hi)
        th = rng.uniform(-math.pi, math.pi)
        ok = all(robot.free_travel_m(x, y, a, 0.3) >= 0.29 for a in (0.0, math.pi / 2, math.pi, -math.pi / 2))
        if ok:
            return float(x), float(y), float(th)
    return tuple(float(v) for v in w.start_pose)  # type: ignore[return-value]


def _nav_trials(nodes: Nodes, config: ServiceConfig, n: int) -> list:
    """Navigation from unknown poses (slide 36): relocate, ask for a random graph target, compare truth."""

    rng = np.random.default_rng([config.sim.seed, 36])
    graph = nodes.planner.ctx.target_graph()
    ids = [nd.target_id for nd in graph.nodes]
    out = []
    if not ids:
        return out
    world_targets = {int(t.target_id): (t.x, t.y, t.theta) for t in nodes.robot.world.targets}
    for i in range(n):
        tid = int(rng.choice(ids))
        nodes.planner.ctx.relocate(*_free_pose(nodes.robot, rng))
        res = nodes.planner.goto(tid, seed=int(config.sim.seed) * 1000 + i)
        out.append((tid, res, tuple(nodes.robot.true_pose), world_targets.get(tid)))
        nodes.planner.ctx.progress("nav-trial", trial=i, target=tid, success=res.success)
    return out


def _write_report(run_dir: Path, nodes: Nodes, result: Any, nav: list, wall_s: float, config: ServiceConfig) -> dict:

    from service.mission.report import pose_to_frame, truth_from_world, write_report

    world = nodes.robot.world
    ref_wTb = nodes.reference_truth or tuple(float(v) for v in world.start_pose)
    traj = np.asarray(nodes.truth, float) if nodes.truth else None
    truth = truth_from_world(world, ref_wTb, traj)
    nav_truth = [(pose_to_frame(ref_wTb, got), pose_to_frame(ref_wTb, want)) if want is not None else (None, None)
                 for _, _, got, want in nav]
    # every image the camera took: tilt calibration, mission and navigation trials (the CPU time's denominator)
    extra = {"mode": "bus, single process", "log": str(run_dir / "run.mcap"), "wall_s": round(wall_s, 2),
             "camera": config.sim.camera, "camera_images": int(nodes.robot.images_taken)}
    command = f"visnav run --world {config.sim.world} --seed {config.sim.seed}"
    if config.sim.camera != "ideal":
        command += f" --camera {config.sim.camera}"
    if config.planner.camera_calibration:
        command += f" --camera-calibration {config.planner.camera_calibration}"
    elif config.planner.calibrate_tilt:
        command += " --calibrate-tilt"
    cal = nodes.planner.tilt_calibration if nodes.planner is not None else None
    if cal is not None and cal.valid:
        extra["camera_tilt_deg"] = f"pitch {math.degrees(cal.pitch_rad):.3f}, roll {math.degrees(cal.roll_rad):.3f}"
        extra["floor_tilt_deg"] = (f"{math.degrees(cal.floor_tilt_rad):.3f} "
                                   f"({'planar model' if cal.planar_motion else 'general estimates'})")
    try:
        return write_report(run_dir, result, truth=truth, nav_truth=nav_truth, extra=extra, command=command)
    except (OSError, ValueError, ImportError) as e:  # disk, NaN metrics in the JSON, no matplotlib
        log.exception("report failed")
        return {"report_error": str(e)}


def run_multiprocess(config: ServiceConfig, mission: str = "scripted", hub: str = "tcp/127.0.0.1:7447",
                     run_dir: Path | None = None, timeout_s: float = 600.0,
                     names: tuple[str, ...] = NODE_NAMES) -> dict:
    """Every node in its own spawned process over TCP on loopback: the estimator listens on `hub`, the
    others listen on an ephemeral loopback port and connect to it (Zenoh gossip links the rest).
    The planner runs `mission`, writes its summary; then all nodes are stopped. Returns the summary
    with `log` (the recorder's MCAP path)."""
    run_dir = Path(run_dir or run_dir_for(config, "mp"))
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path, result_path = run_dir / "run.mcap", run_dir / "planner.json"
    if result_path.exists():
        result_path.unlink()

    def cfg_for(name: str) -> ServiceConfig:
        if name == "estimator":
            return config.with_overrides(**{"bus.listen": [hub], "bus.connect": []})
        return config.with_overrides(**{"bus.listen": ["tcp/127.0.0.1:0"], "bus.connect": [hub]})

    procs: dict[str, tuple] = {}
    try:
        for name in [n for n in NODE_NAMES if n in names and n != "planner"]:
            procs[name] = spawn_node(name, cfg_for(name), log_path=str(log_path) if name == "recorder" else None)
        for name, (p, ready, _) in procs.items():
            if not ready.wait(60):
                raise RuntimeError(f"node {name} did not start within 60 s (exit code {p.exitcode})")
        time.sleep(0.3)  # let the recorder's subscription propagate before the planner speaks
        if "planner" in names:
            procs["planner"] = spawn_node("planner", cfg_for("planner"), mission=mission,
                                          result_path=str(result_path))
            deadline = time.monotonic() + timeout_s
            while not result_path.exists():
                p = procs["planner"][0]
                if not p.is_alive():
                    raise RuntimeError(f"planner exited with code {p.exitcode} before finishing")
                if time.monotonic() > deadline:
                    raise TimeoutError(f"mission did not finish within {timeout_s} s")
                time.sleep(0.1)
            time.sleep(0.3)
        summary = json.loads(result_path.read_text()) if result_path.exists() else {}
    finally:
        for name in ("planner", "driver", "estimator", "recorder"):
            if name in procs:
                p, _, stop = procs[name]
                stop.set()
                p.join(10)
                if p.is_alive():
                    log.warning("node %s did not stop; terminating pid %s", name, p.pid)
                    p.terminate()
                    p.join(5)
    summary["log"] = str(log_path)
    return summary
