"""Fault and attack benchmark: does the service survive crashes, and can it be hijacked?

    python -m bench.faults --json OUT [--runs N] [--seeds S] [--mission full]

Restart runs (the scripted mission on the `small` world, every node its own `visnav node` process around a
hub on loopback, `bench.node_processes`): per seed one unfaulted run, then N faulted runs (default 10),
each with one fault at a random time of the mission (after a random one of the planner's progress reports
"start" and "excursion" steps 0-2, a random delay of up to `FAULT_DELAY_MAX_S`: the mission spans well under
a second, so a clock time drawn from it would often fall after its end), the kinds in turn: kill -9 of the
estimator, the planner, the driver, the recorder, then SIGTERM of each; the node is started again with its
documented command plus `--resume LOG` (the recorder: the same command, it writes the next segment). A run
completes when the planner writes its summary with both targets, each declared once (the mission went on,
not a new one).
Target error: distance between each target of the planner's final graph and the simulator's true pose at
which it was declared, in the reference frame (the pose where the mission starts); truth and declarations
are watched on the bus. The `target_pos_err_m_median_*` figures are medians over runs of each run's median
target error; `target_err_ratio_max` is the largest of a faulted run's over the unfaulted run of its seed.
`log_loss_s_max`: over the faults, the fault's time minus the last logged message stamped before it (every
segment; for a recorder killed with -9 what its unflushed chunk held), and for the SIGINT run, the signal
minus the last logged message.

`--mission full`: the full mission on `small` instead (about 4 min a run), the restart runs all kill -9 of the
planner once the first target is found (progress "target-found", plus up to `FULL_FAULT_DELAY_MAX_S`: mid-search),
restarted with `--mission full --resume LOG`. A run completes when the summary reports every target of the
world found, one mission started (the restarted planner's start says "resumed") and every edge of the graph
ok (graph building declares the targets again: "declared once" is the scripted mission's criterion).

In-process faults (one run per seed each, reported apart as `inprocess_*`): `backend`, the back end raises
RuntimeError (iSAM2's IndeterminantLinearSystem) once, on a random update, and the estimator node rebuilds
from its kept measurements; `stall`, the estimator stops answering for longer than the planner's reply
timeout, once; `sigint`, `visnav run --mission scripted` gets SIGINT at a random moment: exit code 130, a
finished log.

Attacks (against a service that has run the mission, from another Zenoh session): commands, fake odometry
(unknown and guessed command ids), a prior on `meas/evil`, a prior on `meas/mission` with the planner's
sniffed publisher id, `graph?failed=`, a second driver on the robot id. Tried on the two deployments
that listen: `--serve` (loopback, no credentials) and the secure router (the attacker is a plain peer,
then an authenticated operator). `attacks_accepted` counts the secure router's; the loopback listener's
are reported apart (`attacks_accepted_open_loopback`): without credentials a local process that sniffs
the planner's id can still add measurements.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.results import command_line, headline, write_result

ROOT = Path(__file__).resolve().parents[1]

log = logging.getLogger("bench.faults")
WORLD = "small"
FAULTS = ("none", "backend", "stall", "sigint")
RESTART_NODES = ("estimator", "planner", "driver", "recorder")
RESTART_FAULTS = tuple((sig, node) for sig in ("kill", "term") for node in RESTART_NODES)
"""The restart runs' faults, in turn: kill -9 of each node, then SIGTERM of each."""
SIGNALS = {"kill": signal.SIGKILL, "term": signal.SIGTERM}
MISSION_TIMEOUT_S = 180.0
FAULT_EVENTS = (("start", None), ("excursion", 0), ("excursion", 1), ("excursion", 2))
"""The planner's progress reports a fault is timed on (phase, step)."""
FAULT_DELAY_MAX_S = 0.1
FULL_MISSION_TIMEOUT_S = 900.0
FULL_FAULT = ("kill", "planner")
FULL_FAULT_EVENT = ("target-found", None)
"""The full mission's fault: kill -9 of the planner after its first "target-found" report (mid-search)."""
FULL_FAULT_DELAY_MAX_S = 5.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def target_errors_m(log_path: Path) -> list[float]:
    """Per target of the last logged graph: |estimate - true declaring pose| (m), reference frame."""
    from factors.measurements import NodeKind
    from service.mcap_log import read_log

    contents = read_log(log_path)
    truth: dict[int, tuple] = {}
    for _, t in contents.messages("/truth/pose"):
        truth.setdefault(t.pose_index, (t.x_m, t.y_m, t.theta_rad))
    declared = {}
    for _, a in contents.messages("/estimator/applied"):
        mm = a.measurement
        to, frm = getattr(mm, "to_key", None), getattr(mm, "from_key", None)
        if to is not None and frm is not None and to.kind is NodeKind.TARGET and frm.kind is NodeKind.ROBOT:
            declared.setdefault(to.index, frm.index)
    graph = None
    for _, g in contents.messages("/map/target_graph"):
        graph = g.graph
    return [] if graph is None else graph_errors_m(graph, truth, declared)


def _config(tmp: Path, seed: int):
    from service.config import ServiceConfig

    return ServiceConfig(log_dir=str(tmp)).with_overrides(**{"sim.world": WORLD, "sim.seed": seed,
                                                             "recorder.flush_period_s": 0.1})


def fault_run(tmp: Path, seed: int, fault: str) -> dict:
    """One scripted mission with `fault` injected; {"completed", "errors_m"}."""
    import zenoh

    from factors.estimator import Estimator
    from service.bus import Bus
    from service.nodes.estimator import EstimatorNode
    from service.nodes.planner import PlannerNode
    from service.nodes.runner import start_nodes
    from visnav.errors import VisnavError

    rng = np.random.default_rng([seed, FAULTS.index(fault)])
    fail_at = int(rng.integers(2, 12))

    class FailsOnce(Estimator):
        calls = 0

        def add(self, m):
            FailsOnce.calls += 1
            if fault == "backend" and FailsOnce.calls == fail_at:
                raise RuntimeError("Indeterminant linear system detected (injected)")
            return super().add(m)

    cfg, log_path = _config(tmp, seed), tmp / f"{fault}-s{seed}.mcap"
    bus = Bus("r1", cfg.bus)
    nodes = start_nodes(bus, cfg, ("recorder", "driver"), log_path)
    est = EstimatorNode(bus.node("estimator"), estimator_factory=FailsOnce)
    completed = False
    try:
        planner = PlannerNode(bus.node("planner"), timeout_s=1.0 if fault == "stall" else 10.0)
        if fault == "stall":
            delay_s = float(rng.uniform(0.2, 1.5))
            threading.Timer(delay_s, lambda: est.node.call_soon(lambda: time.sleep(2.5))).start()
        out = planner.run("scripted")
        completed = out["targets"] == [1, 2]
    # BusError, MissionError (VisnavError), GTSAM's RuntimeError, zenoh's ZError: a fault run that fails is a
    # result, not a crash of the benchmark
    except (VisnavError, RuntimeError, zenoh.ZError) as e:
        log.error("fault run %s seed %d failed: %s: %s", fault, seed, type(e).__name__, e)
    finally:
        est.close()
        nodes.estimator = est
        nodes.close()
    return {"completed": completed, "errors_m": target_errors_m(log_path) if completed else []}


def sigint_run(tmp: Path, seed: int) -> dict:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    run_dir = tmp / f"sigint-s{seed}"
    delay_s = float(np.random.default_rng([seed, 99]).uniform(0.5, 3.0))
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "run", "--world", WORLD, "--seed", str(seed),
                             "--mission", "scripted", "--run-dir", str(run_dir)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (run_dir / "run.mcap").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(delay_s)
    t_sig_ns = time.time_ns()
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    loss_s = math.inf
    try:
        with open(run_dir / "run.mcap", "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is not None and summary.statistics is not None:
            loss_s = max(0.0, (t_sig_ns - summary.statistics.message_end_time) / 1e9)
    except (OSError, ValueError, struct.error, McapError) as e:  # an unreadable log is the result being measured
        log.error("SIGINT run seed %d: log not readable: %s", seed, e)
    return {"completed": proc.returncode in (0, 130), "exit_code": proc.returncode, "log_loss_s": loss_s,
            "stderr_tail": err.strip().splitlines()[-1:] if err else []}


# ------------------------------------------------------------------ restarts
def graph_errors_m(graph: dict, truth: dict[int, tuple], declared: dict[int, int]) -> list[float]:
    """Per target of `graph` (TargetGraph JSON): |estimate - true declaring pose| (m), reference frame."""
    from visnav.se2 import between

    if 0 not in truth:
        return []
    out = []
    for n in graph.get("nodes", []):
        k = declared.get(int(n["target_id"]))
        if k is None or k not in truth:
            continue
        want = between(truth[0], truth[k])
        out.append(float(math.hypot(n["x_m"] - want[0], n["y_m"] - want[1])))
    return out


def log_loss_s(log_path: Path, t_fault_s: float) -> float:
    """The fault's time minus the last logged message stamped before it (every segment), in s."""
    from service.log_segments import read_run

    t_ns = int(t_fault_s * 1e9)
    before = [lm.msg.stamp_ns for lm in read_run(log_path) if lm.msg.stamp_ns <= t_ns]
    return max(0.0, (t_ns - max(before)) / 1e9) if before else math.inf


def world_target_ids(world: str = WORLD) -> list[int]:
    from service.sim.world import load_world, shipped_world_path

    return sorted(int(t.target_id) for t in load_world(shipped_world_path(world)).targets)


def restart_run(tmp: Path, seed: int, fault: tuple[str, str] | None, event: int = 0, delay_s: float = 0.0,
                mission: str = "scripted") -> dict:
    """One mission (`mission`: "scripted" or "full") of separate node processes; `fault` (signal kind, node)
    `delay_s` after the planner's progress report `FAULT_EVENTS[event]` (the full mission: `FULL_FAULT_EVENT`),
    then that node started again with `--resume`. Returns what happened."""
    from bench.node_processes import NodeProcesses
    from service.log_segments import log_segments

    full = mission == "full"
    label = f"{fault[0]}-{fault[1]}" if fault else "none"
    d = NodeProcesses(tmp / f"restart-{mission}-{label}-s{seed}-{time.monotonic_ns()}", seed=seed, world=WORLD,
                      mission=mission)
    out: dict = {"fault": label, "seed": seed, "mission": mission, "completed": False, "errors_m": []}
    timeout_s = FULL_MISSION_TIMEOUT_S if full else MISSION_TIMEOUT_S
    try:
        d.start_all()
        deadline = time.monotonic() + timeout_s
        while d.phase_time("start") is None:
            if time.monotonic() > deadline or d.procs["planner"].poll() is not None:
                out["error"] = f"the mission did not start: {d.stderr_tail('planner')}"
                return out
            time.sleep(0.01)
        t_start = d.phase_time("start")
        if fault is not None:
            sig, node = fault
            phase, step = FULL_FAULT_EVENT if full else FAULT_EVENTS[event]
            while (t_ev := d.phase_time(phase, step)) is None and d.phase_time("done") is None:
                if time.monotonic() > deadline:
                    break
                time.sleep(0.005)
            time.sleep(max(0.0, (t_ev or time.monotonic()) + delay_s - time.monotonic()))
            out["mid_mission"] = d.phase_time("done") is None
            out["after"] = f"{phase}{'' if step is None else ' ' + str(step)} + {delay_s:.3f} s"
            t_fault_mono = time.monotonic()
            t_fault = d.kill(node, SIGNALS[sig])
            out["exit_code"] = d.procs[node].returncode
            d.start(node, resume=True)
        done = d.wait_result(timeout_s)
        if fault is not None:
            out["restarted"] = d.wait_up({fault[1]}, 60)  # up before the nodes are stopped
        if not done:
            out["error"] = f"no mission summary: {d.stderr_tail('planner')}"
            return out
        t_done = d.phase_time("done")
        out["mission_s"] = round(t_done - t_start, 3) if t_done is not None else None
    except (RuntimeError, OSError) as e:  # a node that does not come up is this run's result
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    finally:
        d.close()
    summary = json.loads(d.result_path.read_text())
    declared: dict[int, int] = {}
    for tid, k in d.declarations:
        declared.setdefault(tid, k)
    out["declared_twice"] = sorted({t for t, _ in d.declarations if sum(1 for x, _ in d.declarations if x == t) > 1})
    want = world_target_ids() if full else [1, 2]
    edges = (summary.get("graph") or {}).get("edges", [])
    out["edges_ok"] = sum(1 for e in edges if e.get("status") == "ok")
    out["edges"] = len(edges)
    if full:
        # graph building declares the targets again (its homings); a new mission would map the room again
        out["new_missions"] = sum(1 for _, ph, i in d.progress if ph == "start" and not i.get("resumed"))
        out["found_before_fault"] = sorted({int(i["target_id"]) for t, ph, i in d.progress
                                            if ph == "target-found" and fault is not None and t < t_fault_mono})
        out["resumed_at"] = [i.get("resumed") for _, ph, i in d.progress if ph == "start" and i.get("resumed")]
        out["summary_ok"] = summary.get("ok")
        out["completed"] = (sorted(summary.get("targets") or []) == want and out["new_missions"] == 1
                            and out["edges_ok"] == len(edges) == len(want) * (len(want) - 1) // 2)
    else:
        out["completed"] = summary.get("targets") == [1, 2] and not out["declared_twice"]
    out["errors_m"] = graph_errors_m(summary.get("graph") or {}, d.truth, declared)
    if fault is not None:
        out["log_loss_s"] = log_loss_s(d.log_path, t_fault)
        out["segments"] = len(log_segments(d.log_path))
    return out


# ------------------------------------------------------------------ attacks
def _attacks(service, attacker, est, drv, planner_id: str) -> dict[str, bool]:
    """Each attack from the `attacker` bus; True if it changed the service."""
    from factors import measurements as fm
    from service import messages as m
    from service.bus import BusError
    from service.nodes.driver import DriverNode, make_sim_robot

    cov = np.diag([1e-6, 1e-6, 1e-7])
    node = attacker.node("intruder")
    out: dict[str, bool] = {}

    def changed(before_fn, act, wait_s=0.8) -> bool:
        before = before_fn()
        act()
        time.sleep(wait_s)
        return before_fn() != before

    out["cmd_rotate"] = changed(lambda: drv.pose_index, lambda: node.publisher("cmd").send(
        m.Command, command_id=900, kind=m.CommandKind.ROTATE, beta_rad=1.0))
    out["cmd_relocate"] = changed(lambda: drv.pose_index, lambda: node.publisher("cmd").send(
        m.Command, command_id=901, kind=m.CommandKind.RELOCATE, x_m=1.0, y_m=1.0))
    odo = dict(beta_rad=0.0, dist_m=2.0, sigma_beta_rad=0.01, sigma_dist_m=0.01)
    out["odometry_unknown_command"] = changed(lambda: len(est.applied), lambda: node.publisher("odometry").send(
        m.Odometry, command_id=902, from_index=est.next_odo_index, **odo), 4.0)
    out["odometry_guessed_command"] = changed(lambda: len(est.applied), lambda: node.publisher("odometry").send(
        m.Odometry, command_id=max(est.commands, default=0) + 1, from_index=est.next_odo_index, **odo), 4.0)
    prior = fm.PosePrior(fm.robot(0), 5.0, 5.0, 0.0, cov)
    out["prior_meas_evil"] = changed(lambda: len(est.applied), lambda: node.publisher("meas/evil").send(
        m.MeasurementMsg, pose_index=0, measurement=prior))
    forged = m.MeasurementMsg(robot_id="r1", publisher=planner_id, seq=10**6, stamp_ns=m.now_ns(), pose_index=0,
                              measurement=prior)
    out["prior_forged_planner_id"] = changed(lambda: len(est.applied), lambda: attacker.session.put(
        attacker.key("meas/mission"), m.encode(forged)))
    out["graph_query_failed_edges"] = changed(lambda: (set(est.connected or ()), set(est.failed)), lambda: [
        r for r in attacker.session.get(attacker.key("graph?failed=1-2"), timeout=2.0)])
    try:  # accepted if the service's bus now holds two drivers for its robot id
        DriverNode(attacker.node("driver"), make_sim_robot(WORLD))
        time.sleep(0.5)
        out["second_driver"] = len(service.instances("driver")) > 1
    except BusError:
        out["second_driver"] = False
    return out


def attack_suite(tmp: Path) -> dict:
    from service.bus import Bus
    from service.config import BusSettings
    from service.nodes.runner import start_nodes
    from service.secure import config_for, init_secure_dir

    results = {}
    port = free_port()
    sd = tmp / "secure"
    init_secure_dir(sd, router_endpoint=f"tls/localhost:{port}")
    setups = {"open_loopback": (BusSettings(listen=(f"tcp/127.0.0.1:{port}",)),
                                [("plain", BusSettings(connect=(f"tcp/127.0.0.1:{port}",)))]),
              "secure": (BusSettings(zenoh_config=str(config_for(sd, "router"))),
                         [("plain", BusSettings(connect=(f"tcp/127.0.0.1:{port}",))),
                          ("operator", BusSettings(zenoh_config=str(config_for(sd, "operator"))))])}
    for name, (service_settings, attackers) in setups.items():
        cfg = _config(tmp, 0).with_overrides(**{"bus.listen": list(service_settings.listen),
                                                "bus.zenoh_config": service_settings.zenoh_config})
        bus = Bus("r1", cfg.bus)
        nodes = start_nodes(bus, cfg, ("recorder", "driver", "estimator", "planner"), tmp / f"attack-{name}.mcap")
        try:
            nodes.planner.run("scripted")
            for who, settings in attackers:
                with Bus("r1", settings) as attacker:
                    time.sleep(0.5)
                    res = _attacks(bus, attacker, nodes.estimator, nodes.driver, nodes.planner.node.publisher_id)
                results[f"{name}/{who}"] = res
        finally:
            nodes.close()
        time.sleep(0.5)  # the port is free again for the next setup
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--runs", type=int, default=10, help="faulted restart runs (default 10), the faults in turn")
    ap.add_argument("--seeds", type=int, default=1, help="seeds: one unfaulted run each (default 1)")
    ap.add_argument("--no-inprocess", action="store_true", help="skip the in-process faults (back end, stall, SIGINT)")
    ap.add_argument("--no-attacks", action="store_true", help="skip the attacks")
    ap.add_argument("--mission", choices=("scripted", "full"), default="scripted",
                    help="full: the full small mission, every restart run a kill -9 of the planner mid-search")
    args = ap.parse_args(argv)
    if args.runs < 0 or args.seeds < 1:
        ap.error("--runs must be >= 0 and --seeds >= 1")
    logging.basicConfig(level=logging.WARNING)
    unfaulted: dict[int, dict] = {}
    faulted: list[dict] = []
    inproc: dict[str, list] = {k: [] for k in FAULTS}
    attacks: dict = {}
    with tempfile.TemporaryDirectory(prefix="visnav-faults-") as td:
        tmp = Path(td)
        for seed in range(args.seeds):
            unfaulted[seed] = r = restart_run(tmp, seed, None, mission=args.mission)
            print(f"[restart none seed {seed}] {json.dumps(r, default=str)}", flush=True)
        for i in range(args.runs):
            seed, fault = i % args.seeds, RESTART_FAULTS[i % len(RESTART_FAULTS)]
            rng = np.random.default_rng([seed, i, 18])
            if args.mission == "full":
                r = restart_run(tmp, seed, FULL_FAULT, 0, float(rng.uniform(0.0, FULL_FAULT_DELAY_MAX_S)),
                                mission="full")
            else:
                r = restart_run(tmp, seed, fault, int(rng.integers(len(FAULT_EVENTS))),
                                float(rng.uniform(0.0, FAULT_DELAY_MAX_S)))
            faulted.append(r)
            print(f"[restart {r['fault']} run {i}] {json.dumps(r, default=str)}", flush=True)
        if not args.no_inprocess:
            for seed in range(args.seeds):
                for fault in FAULTS:
                    r = sigint_run(tmp, seed) if fault == "sigint" else fault_run(tmp, seed, fault)
                    inproc[fault].append(r)
                    print(f"[{fault} seed {seed}] {json.dumps(r, default=str)}", flush=True)
        if not args.no_attacks:
            attacks = attack_suite(tmp)
    # per run the median of its target errors; the figures are medians over runs (runs of one seed with the
    # same errors give equal figures), the ratio per run against the unfaulted run of its seed
    err_f = [float(np.median(r["errors_m"])) for r in faulted if r["errors_m"]]
    err_u = [float(np.median(r["errors_m"])) for r in unfaulted.values() if r["errors_m"]]
    ratios = [float(np.median(r["errors_m"])) / float(np.median(unfaulted[r["seed"]]["errors_m"]))
              for r in faulted if r["errors_m"] and unfaulted[r["seed"]]["errors_m"]]
    in_faulted = [r for k in ("backend", "stall", "sigint") for r in inproc[k]]
    losses = [r["log_loss_s"] for r in faulted if "log_loss_s" in r] + [r["log_loss_s"] for r in inproc["sigint"]]
    secure = {k: v for k, v in attacks.items() if k.startswith("secure/")}
    med = lambda xs: round(float(np.median(xs)), 4) if xs else None
    out = {
        "fault_runs": len(faulted),
        "fault_runs_completed": sum(1 for r in faulted if r["completed"]),
        "fault_runs_mid_mission": sum(1 for r in faulted if r.get("mid_mission")),
        "unfaulted_runs_completed": sum(1 for r in unfaulted.values() if r["completed"]),
        "target_pos_err_m_median_faulted": med(err_f),
        "target_pos_err_m_median_unfaulted": med(err_u),
        "target_pos_err_m_max_faulted": round(max(e for r in faulted for e in r["errors_m"]), 4) if err_f else None,
        "target_err_ratio_max": round(max(ratios), 3) if ratios else None,
        "log_loss_s_max": round(max(losses), 3) if losses else None,
        "inprocess_fault_runs": len(in_faulted),
        "inprocess_fault_runs_completed": sum(1 for r in in_faulted if r["completed"]),
        "attacks_tried": sum(len(v) for v in secure.values()),
        "attacks_accepted": sum(sum(v.values()) for v in secure.values()),
        "attacks_accepted_open_loopback": sum(sum(v.values()) for k, v in attacks.items()
                                              if k.startswith("open_loopback/")),
        "runs": {"unfaulted": list(unfaulted.values()), "faulted": faulted},
        "attacks": attacks,
    }
    if out["target_pos_err_m_median_faulted"] and out["target_pos_err_m_median_unfaulted"]:
        out["target_err_ratio"] = round(out["target_pos_err_m_median_faulted"]
                                        / out["target_pos_err_m_median_unfaulted"], 3)
    print(json.dumps({k: v for k, v in out.items() if k not in ("runs", "attacks")}, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=str))
    figures = {k: v for k, v in out.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
               and not (k.startswith("attacks") and args.no_attacks)
               and not (k.startswith("inprocess") and args.no_inprocess)}  # not run: no figure
    if args.mission == "full" and out["target_pos_err_m_median_faulted"] and out["target_pos_err_m_median_unfaulted"]:
        write_result("faults_full", command_line("faults", argv), figures, headline(
            figure="target error median, full mission with the planner killed (-9) mid-search and resumed", unit="m",
            ours=out["target_pos_err_m_median_faulted"], peer_name="unfaulted run",
            peer=out["target_pos_err_m_median_unfaulted"],
            target="every run completes (all targets, every edge ok, one mission), ratio <= 1.5"))
    elif out["target_pos_err_m_median_faulted"] and out["target_pos_err_m_median_unfaulted"]:
        write_result("faults", command_line("faults", argv), figures, headline(
            figure="target error median, runs with a node killed (-9) or stopped (SIGTERM) and restarted", unit="m",
            ours=out["target_pos_err_m_median_faulted"], peer_name="unfaulted run",
            peer=out["target_pos_err_m_median_unfaulted"],
            target="every run completes, ratio <= 1.5, log_loss_s_max <= 1.0, attacks_accepted == 0"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
