"""The `visnav` command line: thin parsers over importable functions (evo style).

Commands (all accept `--config FILE`, `--robot ID` and the bus options
`--listen EP`, `--connect EP`, `--zenoh-config FILE`):
  run         every node in one process: mission, report, log (`logs/<run>/run.mcap`)
  node NAME   one node (recorder, driver, estimator, planner) as its own process; the vision runs in the
              planner's process
  graph       ask the running service for the target graph (slide-39 table) or a path
  goto ID     ask the running service to navigate to a target (slide 36)
  replay LOG  republish a log on the bus (`--foxglove`: also on a live Foxglove server)
  report LOG  report.md and plots rebuilt from a run log (also a truncated one)
  layout      print the shipped Foxglove layout
  reoptimize LOG  batch-solve the logged measurements; refined graph next to the online one
  calibrate-sic, calibrate-camera  calibration hooks (mission helper / camera tilt)
  config      print visnav.toml: every default (--defaults) or a file's effective settings
  secure init [--dir D]  credentials (CA, per-role certificates and passwords) and Zenoh configs with an ACL;
              then `--secure-dir D [--role R]` on any bus command (docs/deployment.md)

Bad input (arguments, worlds, configs, credentials, an unreachable service) is one line on stderr and exit
code 2 (`service.cli_args`); `graph --from A --to B` without a path and a failed `goto` exit 1; SIGINT/SIGTERM
during a mission exit 130/143 with the log finished (`service.signals`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from service import cli_args as ca
from service.config import DEFAULT_HUB_ENDPOINT, ServiceConfig, load_config
from service.secure import ROLES as SECURE_ROLES

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ helpers
def _bus_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bus")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", type=ca.endpoint,
                   help="Zenoh endpoint to listen on (repeatable)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT", type=ca.endpoint,
                   help=f"Zenoh endpoint to connect to (repeatable; clients default to {DEFAULT_HUB_ENDPOINT})")
    g.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config (routers, TLS, access control)")
    g.add_argument("--secure-dir", metavar="DIR", help="credentials from `visnav secure init --dir DIR`: TLS, "
                   "password and access control (see docs/deployment.md)")
    g.add_argument("--role", choices=SECURE_ROLES, help="the role whose credentials to use (default per command)")
    g.add_argument("--insecure", action="store_true",
                   help="allow listening beyond loopback without credentials (anyone on the network can command)")
    p.add_argument("--config", metavar="FILE",
                   help="visnav.toml: front end, mission, estimator and service settings "
                        "(visnav config --defaults lists every key)")
    p.add_argument("--robot", metavar="ID", help="robot id: key expressions visnav/<ID>/... (default r1)")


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
def _start_live(args: argparse.Namespace, cfg: ServiceConfig, command: str):
    """The `--foxglove [HOST:PORT]` server, or None; a bad address or a taken port exits with one line."""
    if getattr(args, "foxglove", None) is None:
        return None
    from service.live.server import LiveServer, parse_address

    live = LiveServer(*parse_address(args.foxglove), robot_id=cfg.robot_id)  # LiveAddressError: one line, exit 2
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
    live = _start_live(args, cfg, "run")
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
                          layers=load_layers(args))
        g = out.summary.get("graph")
        if g:
            from factors.graph import TargetGraph

            graph = TargetGraph.from_dict(g)
            n = len(graph.nodes)
            display("edges", {"edges_ok": sum(1 for e in graph.edges if e.ok), "edges_total": n * (n - 1) // 2})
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
    if out.metrics:
        print(json.dumps(out.metrics, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out.metrics or out.summary, indent=2, default=str))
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
    with Bus(cfg.robot_id, cfg.bus) as bus:
        replies = bus.query(GOTO_QUERYABLE, {"target": args.target_id}, timeout_s=args.timeout)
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
    live = _start_live(args, cfg, "replay")
    try:
        with Bus(cfg.robot_id, cfg.bus) as bus:
            if live is None:
                n = replay_log(args.log, bus, speed=args.speed)
            else:
                from service.live.replay import replay_live

                n = replay_live(args.log, bus, live, speed=args.speed).sent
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
    from service.nodes.offline import reoptimize_log, side_by_side

    r = reoptimize_log(args.log)
    for bad in r.bad_chunks:
        print(f"visnav reoptimize: skipped {bad}", file=sys.stderr)
    online = r.online or r.isam2
    title = "online (logged)" if r.online is not None else "online (iSAM2 replay; no graph in the log)"
    print(f"{r.n_measurements} measurements{' (log truncated)' if r.truncated else ''}")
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


# ------------------------------------------------------------------- parser
def _foxglove_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="live Foxglove WebSocket server (default 127.0.0.1:8765; port 0 picks a free one)")


def build_parser() -> argparse.ArgumentParser:
    p = ca.OneLineParser(prog="visnav", description="Image-based robot navigation back end.")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", help="run every node in one process: mission, report, MCAP log")
    r.add_argument("--world", help="shipped world name or world TOML (default room)")
    r.add_argument("--seed", type=ca.count, help="simulator seed (default 0)")
    r.add_argument("--camera", choices=["ideal", "realistic"], help="camera profile (default ideal)")
    r.add_argument("--nav-trials", type=ca.count, default=3,
                   help="navigation trials from random unknown poses after the mission (default 3)")
    r.add_argument("--mission", choices=["full", "scripted"], default="full",
                   help="full thesis mission (default) or a short scripted excursion (pipeline check)")
    r.add_argument("--json", metavar="OUT", help="write the result keys as JSON")
    r.add_argument("--log-dir", help="parent of the run directory (default logs)")
    r.add_argument("--run-dir", help="exact run directory (default <log-dir>/<stamp>-<world>-s<seed>)")
    r.add_argument("--serve", action="store_true", help="keep serving graph and goto after the mission (Ctrl-C ends)")
    _foxglove_arg(r)
    r.add_argument("--calibrate-tilt", action="store_true",
                   help="estimate the camera mount tilt from in-place turns before the mission")
    r.add_argument("--camera-calibration", metavar="FILE",
                   help="level the camera with a stored tilt calibration (from `visnav calibrate-camera --out`)")
    _bus_args(r)
    r.set_defaults(func=cmd_run)

    n = sub.add_parser("node", help="run one node as its own process")
    n.add_argument("name", choices=["recorder", "driver", "estimator", "planner"])
    n.add_argument("--world"), n.add_argument("--seed", type=ca.count)
    n.add_argument("--camera", choices=["ideal", "realistic"])
    n.add_argument("--log", metavar="MCAP", help="recorder: output file")
    n.add_argument("--resume", metavar="LOG", help="estimator: rebuild from this run log first")
    n.add_argument("--mission", choices=["full", "scripted", "none"], default="full",
                   help="planner: mission to run before serving goto (default full)")
    n.add_argument("--result", metavar="JSON", help="planner: write the mission summary here")
    _bus_args(n)
    n.set_defaults(func=cmd_node)

    g = sub.add_parser("graph", help="print the running service's target graph (slide 39) or a path")
    g.add_argument("--from", dest="from_id", type=int, metavar="A")
    g.add_argument("--to", dest="to_id", type=int, metavar="B")
    g.add_argument("--json", action="store_true", help="print the raw JSON answer")
    g.add_argument("--timeout", type=ca.positive_float, default=5.0)
    _bus_args(g)
    g.set_defaults(func=cmd_graph)

    t = sub.add_parser("goto", help="ask the running service to drive to a target")
    t.add_argument("target_id", type=int)
    t.add_argument("--timeout", type=ca.positive_float, default=600.0)
    _bus_args(t)
    t.set_defaults(func=cmd_goto)

    rp = sub.add_parser("replay", help="republish a run log on the bus")
    rp.add_argument("log")
    rp.add_argument("--speed", type=ca.non_negative_float, default=1.0, help="pace factor (0: as fast as possible)")
    _foxglove_arg(rp)
    _bus_args(rp)
    rp.set_defaults(func=cmd_replay)

    la = sub.add_parser("layout", help="print the Foxglove layout for visnav's topics (visnav layout > visnav.json)")
    la.set_defaults(func=cmd_layout)

    rr = sub.add_parser("report", help="build report.md and the plots from a run log (also a truncated one)")
    rr.add_argument("log")
    rr.add_argument("--out", metavar="DIR", help="output directory (default: next to the log)")
    rr.set_defaults(func=cmd_report)

    ro = sub.add_parser("reoptimize", help="batch re-optimise a run log; refined graph next to the online one")
    ro.add_argument("log")
    ro.add_argument("--json", metavar="OUT")
    ro.set_defaults(func=cmd_reoptimize)

    cs = sub.add_parser("calibrate-sic", help="regenerate the single image cover table (mission helper)")
    cs.add_argument("--world"), cs.add_argument("--seed", type=ca.count), cs.add_argument("--out")
    cs.add_argument("--quick", action="store_true")
    cs.set_defaults(func=cmd_calibrate_sic)

    cc = sub.add_parser("calibrate-camera", help="estimate the camera mount tilt on the simulated robot")
    cc.add_argument("--world"), cc.add_argument("--seed", type=ca.count)
    cc.add_argument("--camera", choices=["ideal", "realistic"])
    cc.add_argument("--out", metavar="FILE",
                    help="store the calibration as JSON (for `visnav run --camera-calibration`)")
    cc.set_defaults(func=cmd_calibrate_camera)

    cf = sub.add_parser("config", help="print visnav.toml with every default, or a file's effective settings")
    cf.add_argument("--defaults", action="store_true", help="every field with its default and a comment")
    cf.add_argument("--config", metavar="FILE", help="validate FILE and print the settings it gives")
    cf.set_defaults(func=cmd_config)
    se = sub.add_parser("secure", help="generate credentials: CA, per-role certificates and passwords, Zenoh "
                        "configs with a default-deny access-control list")
    se.add_argument("action", choices=["init"])
    se.add_argument("--dir", default="secure", help="output directory (default ./secure)")
    se.add_argument("--router", default="tls/localhost:7447", type=ca.endpoint, metavar="ENDPOINT",
                    help="where the router listens and the roles connect (default tls/localhost:7447)")
    se.add_argument("--host", action="append", metavar="NAME",
                    help="host name or IP the router's certificate names (repeatable; default localhost, 127.0.0.1)")
    se.add_argument("--robot", metavar="ID", help="robot id the access-control list covers (default r1)")
    se.set_defaults(func=cmd_secure)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    stderr = logging.StreamHandler(sys.stderr)  # log lines on stderr with -v; warnings always
    stderr.setLevel(logging.DEBUG if args.verbose else logging.WARNING)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, handlers=[stderr],
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.verbose:
        logging.getLogger("matplotlib").setLevel(logging.WARNING)
    if not args.command:
        parser.print_help()
        return 0
    try:
        return ca.report_errors(f"visnav {args.command}", lambda: int(args.func(args) or 0), verbose=args.verbose)
    finally:
        from service.bus import close_open_buses

        if close_open_buses():  # left open by a start-up that failed half way: it would hang the exit
            log.debug("closed Zenoh sessions left open")


if __name__ == "__main__":
    sys.exit(main())
