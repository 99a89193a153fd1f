"""The `visnav` commands: one `cmd_*` function per subcommand over importable functions, and the
configuration layering they share (`load_layers`, `make_config`). The parser is in `service.cli`."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from service import cli_args as ca
from service.config import DEFAULT_HUB_ENDPOINT, ServiceConfig, load_config

log = logging.getLogger("service.cli")


def load_layers(args: argparse.Namespace):
    """The whole `visnav.toml` of `--config` (front end, mission, estimator sections) as a `VisnavConfig`;
    None without a file or for a service-only file (the shipped defaults then)."""
    path = getattr(args, "config", None)
    if not path:
        return None
    from service.config import VISNAV_SECTIONS
    from service.visnav_config import config_from_tables, read_toml

    data = read_toml(path)
    return config_from_tables(data) if any(k in VISNAV_SECTIONS for k in data) else None


def with_edge_policy(layers, edges: str | None):
    """`layers` (None: the defaults) with `[mission] edges` replaced by `--edges` when given."""
    if edges is None:
        return layers
    import dataclasses

    from service.mission.edge_selection import EdgePolicy
    from service.visnav_config import VisnavConfig

    layers = layers or VisnavConfig()
    return dataclasses.replace(layers, mission=dataclasses.replace(layers.mission, edges=EdgePolicy(edges)))


def make_config(args: argparse.Namespace, default_listen: tuple[str, ...] = (),
                default_connect: tuple[str, ...] = (), default_role: str = "operator") -> ServiceConfig:
    """Config file, then command-line overrides; bus endpoints default per command."""
    try:
        cfg = load_config(getattr(args, "config", None))
    except UnicodeDecodeError:
        raise ca.InputError(f"config file {args.config} is not a text TOML file") from None
    listen = getattr(args, "listen", None)
    connect = getattr(args, "connect", None)
    zcfg = getattr(args, "zenoh_config", None)
    if getattr(args, "secure_dir", None):
        from service.secure import config_for

        if zcfg:
            raise ca.InputError("--secure-dir and --zenoh-config exclude each other")
        zcfg = str(config_for(args.secure_dir, args.role or default_role))
    elif getattr(args, "role", None):
        raise ca.InputError("--role needs --secure-dir")
    if not zcfg and not getattr(args, "insecure", False):
        ca.check_loopback_only(listen or list(cfg.bus.listen))
    if not listen and not cfg.bus.listen and not zcfg:
        listen = list(default_listen)
    if not connect and not cfg.bus.connect and not zcfg:
        connect = list(default_connect)
    return cfg.with_overrides(**{
        "robot_id": getattr(args, "robot", None),
        "log_dir": getattr(args, "log_dir", None),
        "bus.listen": listen or None, "bus.connect": connect or None, "bus.zenoh_config": zcfg,
        "sim.world": getattr(args, "world", None), "sim.seed": getattr(args, "seed", None),
        "sim.camera": getattr(args, "camera", None),
        "planner.calibrate_tilt": True if getattr(args, "calibrate_tilt", False) else None,
        "planner.camera_calibration": getattr(args, "camera_calibration", None),
    })


# ------------------------------------------------------------------ commands
def _start_live(args: argparse.Namespace, cfg: ServiceConfig, channels: dict[str, str] | None = None,
                robot_id: str | None = None):
    """The `--foxglove [HOST:PORT]` server, or None; a bad address or a taken port exits with one line.
    `channels`: a replay's log topics (else the bus's fixed topics), made before a client can connect."""
    if getattr(args, "foxglove", None) is None:
        return None
    from service.live.server import LiveServer, parse_address

    # LiveAddressError: one line, exit 2
    live = LiveServer(*parse_address(args.foxglove), robot_id=robot_id or cfg.robot_id, channels=channels)
    print(f"foxglove: {live.url}", file=sys.stderr, flush=True)
    return live


def cmd_run(args: argparse.Namespace) -> int:
    from service.live.progress import ProgressDisplay, log_to_file
    from service.nodes.runner import run_all, run_dir_for

    # The embedded default opens no port; --serve (graph/goto clients) listens on loopback unless told.
    cfg = make_config(args, default_listen=(DEFAULT_HUB_ENDPOINT,) if args.serve else (), default_role="router")
    ca.check_world(cfg.sim.world)
    if cfg.planner.camera_calibration:
        from service.calibration_store import CalibrationFileError, load_tilt_calibration

        try:  # refuse a bad file before any node starts
            load_tilt_calibration(cfg.planner.camera_calibration)
        except CalibrationFileError as e:
            print(f"visnav run: {e}", file=sys.stderr)
            return 2
    from service.signals import MissionInterrupted, interrupt_on_signals

    run_dir = Path(args.run_dir) if args.run_dir else run_dir_for(cfg)
    log_to_file(run_dir / "visnav.log")
    live = _start_live(args, cfg)
    display = ProgressDisplay(sys.stderr)
    if display.live and getattr(args, "verbose", False):
        _log_through(display.console)
    where: dict = {"phase": "start"}
    interrupts = None

    def progress(phase: str, info: dict) -> None:
        where.update(phase=phase, info=info)
        display(phase, info)
        interrupts.check()  # a signal that came while nodes were starting stops the mission here

    def on_nodes(nodes) -> None:
        ctx = nodes.planner.ctx
        display.set_counters(lambda: (ctx.images_taken, ctx.travel_m))

    g = None
    interrupted: MissionInterrupted | None = None
    try:
        with interrupt_on_signals() as interrupts:
            out = run_all(cfg, mission=args.mission, nav_trials=args.nav_trials, run_dir=run_dir,
                          on_progress=progress, serve=args.serve, live=live, on_nodes=on_nodes,
                          layers=with_edge_policy(load_layers(args), args.edges))
        g = out.summary.get("graph")
        if g:
            from factors.graph import TargetGraph

            graph = TargetGraph.from_dict(g)
            # the edges driven: a pair the sparse graph never planned is not counted as not ok
            display("edges", {"edges_ok": sum(1 for e in graph.edges if e.ok), "edges_total": len(graph.edges)})
    except MissionInterrupted as e:
        interrupted = e
    finally:
        display.close()
        if live is not None:
            live.close()
    if interrupted is not None:
        info = " ".join(f"{k}={v}" for k, v in where.get("info", {}).items() if not isinstance(v, (list, dict)))
        print(f"visnav run: {interrupted.signal_name}: mission stopped in phase {where['phase']}"
              f"{(' (' + info + ')') if info else ''}; log: {run_dir / 'run.mcap'}", file=sys.stderr)
        return interrupted.exit_code
    if g:
        print(graph.table())
    print(f"log: {out.log_path}")
    if out.summary.get("map"):
        print(f"map: {out.summary['map']}")
    if out.metrics:
        print(json.dumps(out.metrics, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out.metrics or out.summary, indent=2, default=str))
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """`visnav serve --map PATH`: the service on a stored map, without exploring (`service.map_service`)."""
    from service.live.progress import log_to_file
    from service.map_service import serve_map
    from service.map_store import load_map
    from service.nodes.runner import run_dir_for

    stored = load_map(args.map)  # MapError: one line, exit 2, before any node starts
    if not args.world and not stored.source.world:
        raise ca.InputError(f"map {args.map} records no world: give --world")
    cfg = make_config(args, default_listen=(DEFAULT_HUB_ENDPOINT,), default_role="router")
    if not args.world:
        cfg = cfg.with_overrides(**{"sim.world": stored.source.world})
    if not args.camera and stored.source.camera_profile:
        cfg = cfg.with_overrides(**{"sim.camera": stored.source.camera_profile})
    ca.check_world(cfg.sim.world)
    run_dir = Path(args.run_dir) if args.run_dir else run_dir_for(cfg, "serve")
    log_to_file(run_dir / "visnav.log")
    live = _start_live(args, cfg)
    from service.signals import MissionInterrupted

    try:
        return serve_map(cfg, stored, run_dir, live=live, layers=load_layers(args))
    except MissionInterrupted as e:
        print(f"visnav serve: {e.signal_name}: stopped while starting or placing new targets (the map on disk is "
              f"whole); log: {run_dir / 'run.mcap'}", file=sys.stderr)
        return e.exit_code
    finally:
        if live is not None:
            live.close()


def cmd_add_target(args: argparse.Namespace) -> int:
    """`visnav add-target --map PATH --id N --image FILE`: a new target for a stored map (`service.map_targets`)."""
    from service.map_targets import add_target, unplaced_targets

    stored = add_target(args.map, args.id, args.image)  # MapError: one line, exit 2
    print(f"target {args.id} added to map {stored.path} (unplaced: {', '.join(map(str, unplaced_targets(stored)))}); "
          f"`visnav serve --map {stored.path}` searches for it and connects it to the graph")
    return 0


def _log_through(console) -> None:
    """-v on a terminal: log lines go through the rich console, above the live progress line."""
    from rich.logging import RichHandler

    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler):
            root.removeHandler(h)
    root.addHandler(RichHandler(console=console, show_path=False))


def cmd_node(args: argparse.Namespace) -> int:
    from service.nodes.runner import node_main

    listen = (args.listen or []) or ["tcp/127.0.0.1:0"]
    cfg = make_config(args, default_listen=tuple(listen), default_connect=(DEFAULT_HUB_ENDPOINT,),
                      default_role=args.name)
    if args.name == "driver":
        ca.check_world(cfg.sim.world)
    if args.resume:
        from service.log_segments import log_segments

        if args.name == "recorder":
            raise ca.InputError("--resume is for the estimator, the planner and the driver; a restarted recorder "
                                "writes the next segment of --log by itself")
        if not log_segments(args.resume):
            raise ca.InputError(f"--resume {args.resume}: no such log")
        if args.name == "planner" and args.mission == "full":  # MissionError: no checkpoint, one line, exit 2
            from service.nodes.planner_resume import planner_state_from_log

            planner_state_from_log(args.resume).full_mission(args.resume)
    if args.listen or cfg.bus.zenoh_config:
        cfg = cfg.with_overrides(**{"bus.listen": args.listen or []})
    from service.signals import MissionInterrupted

    try:  # node_main stops a start-up or the planner's mission cleanly on a signal; once serving it returns 0
        return node_main(args.name, cfg, log_path=args.log, resume_log=args.resume, mission=args.mission,
                         result_path=args.result, layers=load_layers(args))
    except MissionInterrupted as e:
        print(f"visnav node {args.name}: {e.signal_name}: stopped", file=sys.stderr)
        return e.exit_code


def query_graph(cfg: ServiceConfig, a: int | None = None, b: int | None = None, timeout_s: float = 5.0) -> dict:
    """Ask the estimator's `graph` queryable; returns its JSON answer."""
    from service.bus import Bus, BusError
    from service.messages import GRAPH_QUERYABLE

    with Bus(cfg.robot_id, cfg.bus) as bus:
        params = {"from": a, "to": b} if a is not None and b is not None else None
        replies = []
        import time

        deadline = time.monotonic() + timeout_s
        while not replies and time.monotonic() < deadline:  # the link may need a moment to come up
            replies = bus.query(GRAPH_QUERYABLE, params, timeout_s=max(0.5, deadline - time.monotonic()))
            if not replies:
                time.sleep(0.2)
        if not replies:
            raise BusError(f"no estimator answered on visnav/{cfg.robot_id}/graph within {timeout_s} s "
                           f"(connect: {list(cfg.bus.connect)})")
        return json.loads(replies[0])


def cmd_graph(args: argparse.Namespace) -> int:
    cfg = make_config(args, default_connect=(DEFAULT_HUB_ENDPOINT,))
    if (args.from_id is None) != (args.to_id is None):
        raise ca.InputError("--from and --to go together")
    ans = query_graph(cfg, args.from_id, args.to_id, args.timeout)
    if args.json:
        print(json.dumps(ans, indent=2))
        return 0
    print(ans["table"])
    if not ans["graph"].get("nodes"):
        print("(no targets in the graph yet)")
    if "path" in ans:
        p = ans["path"]
        if p["ok"]:
            print(f"path {' -> '.join(map(str, p['target_ids']))}  cost {p['cost']:.3f}")
        else:
            print(f"no path {args.from_id} -> {args.to_id}: {p['reason']}", file=sys.stderr)
            return ca.EXIT_NO_PATH
    return 0


def cmd_goto(args: argparse.Namespace) -> int:
    from service.bus import Bus, BusError
    from service.messages import GOTO_QUERYABLE, GotoResult, decode

    cfg = make_config(args, default_connect=(DEFAULT_HUB_ENDPOINT,))
    import time

    deadline = time.monotonic() + args.timeout
    with Bus(cfg.robot_id, cfg.bus) as bus:
        replies = []
        while not replies and time.monotonic() < deadline:  # no planner up yet (a service still starting):
            replies = bus.query(GOTO_QUERYABLE, {"target": args.target_id},  # the query returns at once, ask again
                                timeout_s=max(0.5, deadline - time.monotonic()))
            if not replies:
                time.sleep(0.2)
    if not replies:
        raise BusError(f"no planner answered on visnav/{cfg.robot_id}/goto within {args.timeout} s")
    res = decode(replies[0], GotoResult)
    print(json.dumps({"success": res.success, "target_id": res.target_id, "path": list(res.path),
                      "final_pose": [res.x_m, res.y_m, res.theta_rad], "reason": res.reason}))
    return 0 if res.success else 1


def cmd_replay(args: argparse.Namespace) -> int:
    from service.bus import Bus
    from service.nodes.offline import replay_log

    cfg = make_config(args, default_connect=(DEFAULT_HUB_ENDPOINT,))
    if not Path(args.log).is_file():
        raise ca.InputError(f"log {args.log} does not exist")
    run = None
    if getattr(args, "foxglove", None) is not None:
        from service.live.replay import read_replay_log

        run = read_replay_log(args.log)
    live = _start_live(args, cfg, channels=run.topics if run else None, robot_id=run.robot_id if run else None)
    try:
        with Bus(cfg.robot_id, cfg.bus) as bus:
            if live is None:
                n = replay_log(args.log, bus, speed=args.speed)
            else:
                from service.live.replay import replay_live

                n = replay_live(run, bus, live, speed=args.speed).sent
    finally:
        if live is not None:
            live.close()
    print(f"replayed {n} messages from {args.log}")
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    from importlib import resources

    sys.stdout.write(resources.files("service.live").joinpath("layout.json").read_text())
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from service.live.log_report import report_from_log

    logging.getLogger("service.mcap_log").setLevel(logging.ERROR)  # the truncation is said once, below
    rep = report_from_log(args.log, args.out)  # LogReportError, FileNotFoundError: one line, exit 2
    if rep.truncated:
        print(f"log truncated after {rep.n_messages} messages", file=sys.stderr)
    print(f"report: {rep.report_path}")
    return 0


def cmd_reoptimize(args: argparse.Namespace) -> int:
    from service.nodes.offline import reoptimize_logs, side_by_side

    r = reoptimize_logs(args.log)
    for bad in r.bad_chunks:
        print(f"visnav reoptimize: skipped {bad}", file=sys.stderr)
    online = r.online or r.isam2
    title = "online (logged)" if r.online is not None else "online (iSAM2 replay; no graph in the log)"
    logs = f" from {len(args.log)} logs" if len(args.log) > 1 else ""
    print(f"{r.n_measurements} measurements{logs}{' (log truncated)' if r.truncated else ''}")
    print(side_by_side(online.table(), r.batch.table(), (title, "batch LM")))
    print(f"largest target shift: {r.max_target_shift_sigma():.2f} sigma")
    if args.json:
        Path(args.json).write_text(json.dumps({"online": online.to_dict(), "batch": r.batch.to_dict(),
                                               "n_measurements": r.n_measurements, "truncated": r.truncated,
                                               "max_target_shift_sigma": r.max_target_shift_sigma()}, indent=2))
    return 0


def cmd_calibrate_sic(args: argparse.Namespace) -> int:
    from service.sim.sic_calibration import calibrate_sic_main
    return int(calibrate_sic_main(args) or 0)


def calibrate_camera(world: str = "small", camera: str = "realistic", seed: int = 0):
    """Tilt calibration (frontend.calibration) driven on a simulated robot; returns the TiltCalibration."""
    from frontend.calibration import calibrate_tilt
    from service.nodes.driver import make_sim_robot

    robot = make_sim_robot(world, camera, seed)
    return calibrate_tilt(robot, robot.camera), robot


def cmd_calibrate_camera(args: argparse.Namespace) -> int:
    ca.check_world(args.world or "small")
    cal, robot = calibrate_camera(args.world or "small", args.camera or "realistic", args.seed or 0)
    import math

    true = getattr(robot.profile, "true", None) or getattr(robot, "true_camera", lambda: None)()
    print(f"valid={cal.valid}{f' ({cal.reason})' if cal.reason else ''} pitch={math.degrees(cal.pitch_rad):.3f} deg "
          f"roll={math.degrees(cal.roll_rad):.3f} deg residual={cal.residual_rad:.2e} rad "
          f"floor_tilt={math.degrees(cal.floor_tilt_rad):.3f} deg planar_motion={cal.planar_motion}")
    if true is not None and hasattr(true, "pitch_rad"):
        print(f"simulator truth (mount, incl. floor jitter): pitch={math.degrees(true.pitch_rad):.3f} deg "
              f"roll={math.degrees(true.roll_rad):.3f} deg")
    if cal.valid and getattr(args, "out", None):
        from service.calibration_store import save_tilt_calibration

        world, camera, seed = args.world or "small", args.camera or "realistic", args.seed or 0
        path = save_tilt_calibration(args.out, cal, source=f"simulator {world}/{camera} seed {seed}")
        print(f"stored in {path} (use: visnav run --camera {camera} --camera-calibration {path})")
    return 0 if cal.valid else 1


def cmd_config(args: argparse.Namespace) -> int:
    from service.visnav_config import load_config as load_visnav_config
    from service.visnav_config import to_toml

    print(to_toml(load_visnav_config(None if args.defaults else args.config)), end="")
    return 0


def cmd_secure(args: argparse.Namespace) -> int:
    from service.secure import init_secure_dir

    if args.action != "init":
        raise ca.InputError(f"unknown action {args.action!r}")
    written = init_secure_dir(args.dir, robot_id=args.robot or "r1", router_endpoint=args.router,
                              hosts=tuple(args.host or ("localhost", "127.0.0.1")))
    print(f"credentials for {len(written)} roles in {Path(args.dir).resolve()} (keep it private; copy a role's "
          f"<role>.json5, <role>.pem, <role>.key and ca.pem to the machine that runs it)")
    print(f"router: visnav run --serve --secure-dir {args.dir}   operator: visnav graph --secure-dir {args.dir}")
    return 0
