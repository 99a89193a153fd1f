"""The `visnav` command line: thin parsers over importable functions (evo style).

Commands (all accept `--config FILE`, `--robot ID` and the bus options
`--listen EP`, `--connect EP`, `--zenoh-config FILE`):
  run         every node in one process: mission, report, log (`logs/<run>/run.mcap`)
  serve --map PATH  the service on a stored map (`<run dir>/map` of a `visnav run`): graph and goto, no
              exploring; the simulator driver drives in the map's world (or `--world`)
  add-target --map PATH --id N --image FILE  a new target for a stored map; `serve` then searches for it
              on the stored room map and connects it to the graph
  node NAME   one node (recorder, driver, estimator, planner) as its own process; the vision runs in the
              planner's process
  graph       ask the running service for the target graph (slide-39 table) or a path
  goto ID     ask the running service to navigate to a target (slide 36)
  replay LOG  republish a log on the bus (`--foxglove`: also on a live Foxglove server)
  report LOG  report.md and plots rebuilt from a run log (also a truncated one)
  layout      print the shipped Foxglove layout
  reoptimize LOG [SESSION_LOG ...]  batch-solve the logged measurements (a mission's and its later sessions'
              on the stored map: one graph); refined graph next to the online one
  calibrate-sic, calibrate-camera  calibration hooks (mission helper / camera tilt)
  config      print visnav.toml: every default (--defaults) or a file's effective settings
  secure init [--dir D]  credentials (CA, per-role certificates and passwords) and Zenoh configs with an ACL;
              then `--secure-dir D [--role R]` on any bus command (docs/deployment.md)

Bad input (arguments, worlds, configs, credentials, an unreachable service) is one line on stderr and exit
code 2 (`service.cli_args`); `graph --from A --to B` without a path and a failed `goto` exit 1; SIGINT/SIGTERM
during a mission exit 130/143 with the log finished (`service.signals`).

The parser and `main` (the console-script entry point) are here; the commands are in
`service.cli_commands`.
"""

from __future__ import annotations

import argparse
import logging
import sys

from service import cli_args as ca
from service.cli_commands import (
    calibrate_camera,
    cmd_add_target,
    cmd_calibrate_camera,
    cmd_calibrate_sic,
    cmd_config,
    cmd_goto,
    cmd_graph,
    cmd_layout,
    cmd_node,
    cmd_reoptimize,
    cmd_replay,
    cmd_report,
    cmd_run,
    cmd_secure,
    cmd_serve,
    load_layers,
    make_config,
    query_graph,
)
from service.config import DEFAULT_HUB_ENDPOINT
from service.secure import ROLES as SECURE_ROLES

__all__ = ["build_parser", "calibrate_camera", "load_layers", "main", "make_config", "query_graph"]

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
    r.add_argument("--edges", choices=["all", "sparse", "auto"],
                   help="target pairs the graph building drives: all, sparse (nearest neighbours, 2-connected) "
                        "or auto (all up to 6 targets, sparse above; default, or [mission] edges of --config)")
    _foxglove_arg(r)
    r.add_argument("--calibrate-tilt", action="store_true",
                   help="estimate the camera mount tilt from in-place turns before the mission")
    r.add_argument("--camera-calibration", metavar="FILE",
                   help="level the camera with a stored tilt calibration (from `visnav calibrate-camera --out`)")
    _bus_args(r)
    r.set_defaults(func=cmd_run)

    sv = sub.add_parser("serve", help="serve graph and goto on a stored map (no exploring; Ctrl-C ends)")
    sv.add_argument("--map", required=True, metavar="PATH", help="map directory (`<run dir>/map` of a visnav run)")
    sv.add_argument("--world", help="world the simulator driver drives in (default: the map's)")
    sv.add_argument("--seed", type=ca.count, help="simulator seed (default 0)")
    sv.add_argument("--camera", choices=["ideal", "realistic"], help="camera profile (default: the map's)")
    sv.add_argument("--log-dir", help="parent of the session's run directory (default logs)")
    sv.add_argument("--run-dir", help="exact run directory of the session's log")
    _foxglove_arg(sv)
    _bus_args(sv)
    sv.set_defaults(func=cmd_serve)

    at = sub.add_parser("add-target", help="add a target image to a stored map (serve then places it)")
    at.add_argument("--map", required=True, metavar="PATH", help="map directory")
    at.add_argument("--id", required=True, type=ca.count, metavar="N", help="the new target's id")
    at.add_argument("--image", required=True, metavar="FILE", help="the target image (PNG or JPEG, camera size)")
    at.set_defaults(func=cmd_add_target)

    n = sub.add_parser("node", help="run one node as its own process")
    n.add_argument("name", choices=["recorder", "driver", "estimator", "planner"])
    n.add_argument("--world"), n.add_argument("--seed", type=ca.count)
    n.add_argument("--camera", choices=["ideal", "realistic"])
    n.add_argument("--log", metavar="MCAP",
                   help="recorder: output file (an existing one is kept: a restart writes run.1.mcap, run.2.mcap, ..)")
    n.add_argument("--resume", metavar="LOG",
                   help="estimator, planner, driver: take up the state logged in this run log (all segments) first")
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
    ro.add_argument("log", nargs="+", help="a run log; after a mission's log, the logs of later sessions on its "
                    "map (`visnav serve --map`) give one joint graph")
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


def _run(args: argparse.Namespace) -> int:
    """The command, in a process with visnav's CPU settings (`service.process_tuning`)."""
    from service.process_tuning import tune_process

    tune_process()
    return int(args.func(args) or 0)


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
        return ca.report_errors(f"visnav {args.command}", lambda: _run(args), verbose=args.verbose)
    finally:
        from service.bus import close_open_buses

        if close_open_buses():  # left open by a start-up that failed half way: it would hang the exit
            log.debug("closed Zenoh sessions left open")


if __name__ == "__main__":
    sys.exit(main())
