"""The service as the documented separate processes, for crash and restart runs.

Each node is `visnav node NAME ... --connect HUB` (`python -m service.cli node`), the command
docs/deployment.md gives; the hub is this process's bus, listening on a free loopback port (the router's
place on the robot: killing a node never takes the bus down). A node is killed (`kill(name, SIGKILL)`) and
started again with the same command plus `--resume LOG` (the recorder: the same command, it writes the next
segment). The planner's progress (`status/planner`) is watched here, so a fault can be timed on it, and so are the
simulator's truth and the planner's target declarations (evaluation: the errors do not depend on the log,
which misses what is published while the recorder is down).
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from service.bus import BusError

ROOT = Path(__file__).resolve().parents[1]
START_ORDER = ("recorder", "driver", "estimator")
"""Started first, in this order; the planner (it waits for the driver and the estimator) then."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class NodeProcesses:
    """Recorder, driver, estimator and planner processes on one robot id around a hub on loopback."""

    def __init__(self, run_dir: Path, seed: int = 0, world: str = "small", mission: str = "scripted",
                 robot_id: str = "r1", config_text: str = "", hub_node: str = ""):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.seed, self.world, self.mission, self.robot_id = seed, world, mission, robot_id
        self.log_path = self.run_dir / "run.mcap"
        self.result_path = self.run_dir / "planner.json"
        self.config_path = self.run_dir / "visnav.toml"
        self.config_path.write_text(config_text)
        self.hub_endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.hub_node = hub_node  # "": this process is the hub; a node's name: that node listens, this connects
        self.hub = None
        self.procs: dict[str, subprocess.Popen] = {}
        self.starts: dict[str, int] = {}
        self.progress: list[tuple[float, str, dict]] = []
        self._lock = threading.Lock()
        self.truth: dict[int, tuple[float, float, float]] = {}
        self.declarations: list[tuple[int, int]] = []
        if not hub_node:
            self._open_watch()

    def _open_watch(self) -> None:
        """This process's bus: the hub itself, or (`hub_node`) a peer connected to that node's endpoint."""
        from service.bus import Bus
        from service.config import BusSettings
        from service.messages import MeasurementMsg, NodeStatus, TruthPose

        self.hub = Bus(self.robot_id, BusSettings(listen=("tcp/127.0.0.1:0",), connect=(self.hub_endpoint,))
                       if self.hub_node else BusSettings(listen=(self.hub_endpoint,)))
        watch = self.hub.node("bench")
        watch.subscribe("status/planner", self._on_planner, NodeStatus)
        watch.subscribe("truth/pose", self._on_truth, TruthPose)
        watch.subscribe("meas/mission", self._on_measurement, MeasurementMsg)

    def _on_planner(self, key: str, st) -> None:
        with self._lock:
            self.progress.append((time.monotonic(), st.phase, dict(st.info)))

    def _on_truth(self, key: str, t) -> None:  # evaluation only: the simulator's truth, first per index
        with self._lock:
            self.truth.setdefault(t.pose_index, (t.x_m, t.y_m, t.theta_rad))

    def _on_measurement(self, key: str, msg) -> None:
        from factors.measurements import NodeKind, PoseCoincidence

        c = msg.measurement
        if isinstance(c, PoseCoincidence) and c.to_key.kind is NodeKind.TARGET and c.from_key.kind is NodeKind.ROBOT:
            with self._lock:
                self.declarations.append((c.to_key.index, c.from_key.index))

    def phase_time(self, phase: str, step: int | None = None) -> float | None:
        """When the planner first reported `phase` (with info step `step`, if given; monotonic s), or None."""
        with self._lock:
            return next((t for t, ph, info in self.progress
                         if ph == phase and (step is None or info.get("step") == step)), None)

    def command(self, name: str, resume: bool = False) -> list[str]:
        """The documented command for `name` (with `--resume LOG` for a restart of a stateful node)."""
        link = ["--listen", self.hub_endpoint] if name == self.hub_node else ["--connect", self.hub_endpoint]
        cmd = [sys.executable, "-m", "service.cli", "node", name, *link, "--robot",
               self.robot_id, "--config", str(self.config_path), "--world", self.world, "--seed", str(self.seed)]
        if name == "recorder":
            cmd += ["--log", str(self.log_path)]
        if name == "planner":
            cmd += ["--mission", self.mission, "--result", str(self.result_path)]
        if resume and name != "recorder":
            cmd += ["--resume", str(self.log_path)]
        return cmd

    def start(self, name: str, resume: bool = False) -> subprocess.Popen:
        n = self.starts.get(name, 0)
        self.starts[name] = n + 1
        err = open(self.run_dir / f"{name}.{n}.stderr", "w")
        p = subprocess.Popen(self.command(name, resume), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        err.close()
        self.procs[name] = p
        return p

    def wait_up(self, names: set[str], timeout_s: float = 60.0) -> bool:
        """The claimed nodes in `names` visible on the bus (the recorder: its log file exists)."""
        deadline = time.monotonic() + timeout_s
        claimed = set(names) - {"recorder"}
        while time.monotonic() < deadline:
            for name in names:
                p = self.procs.get(name)
                if p is not None and p.poll() is not None:
                    raise RuntimeError(f"node {name} exited with code {p.returncode}: {self.stderr_tail(name)}")
            rec_ok = "recorder" not in names or self.segment(self.starts.get("recorder", 1) - 1).exists()
            if rec_ok and (not claimed or claimed <= self.hub.alive()):
                return True
            time.sleep(0.2)
        return False

    def segment(self, n: int) -> Path:
        """The log segment the recorder's n-th start writes (0: `run.mcap`)."""
        from service.log_segments import segment_path

        return segment_path(self.log_path, n)

    def start_all(self) -> None:
        order = ([self.hub_node] if self.hub_node else []) + [n for n in START_ORDER if n != self.hub_node]
        for name in order:
            self.start(name)
            if name == self.hub_node:
                deadline = time.monotonic() + 60
                while self.hub is None:
                    try:
                        self._open_watch()
                    except BusError:  # not listening yet
                        if time.monotonic() > deadline or self.procs[name].poll() is not None:
                            tail = self.stderr_tail(name)
                            raise RuntimeError(f"the hub node {name} did not come up: {tail}") from None
                        time.sleep(0.5)
        if not self.wait_up(set(START_ORDER)):
            raise RuntimeError("nodes did not come up within 60 s")
        time.sleep(0.5)  # the recorder's subscription reaches every node before the planner speaks
        self.start("planner")

    def kill(self, name: str, sig: int = signal.SIGKILL) -> float:
        """Send `sig` to the node's process and wait for it to end; returns the time of the signal (unix s)."""
        p = self.procs[name]
        t = time.time()
        p.send_signal(sig)
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
        return t

    def wait_result(self, timeout_s: float) -> bool:
        """The planner's mission summary written (False: the planner ended without one, or timeout)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.result_path.exists():
                return True
            p = self.procs.get("planner")
            if p is not None and p.poll() is not None and not self.result_path.exists():
                return False
            time.sleep(0.2)
        return False

    def stderr_tail(self, name: str, lines: int = 3) -> str:
        n = self.starts.get(name, 1) - 1
        path = self.run_dir / f"{name}.{n}.stderr"
        text = path.read_text(errors="replace").strip().splitlines() if path.exists() else []
        return " | ".join(text[-lines:])

    def close(self) -> None:
        """SIGTERM to every node still running (planner first, recorder last: its log is finished), then the hub."""
        try:
            for name in ("planner", "driver", "estimator", "recorder"):
                p = self.procs.get(name)
                if p is not None and p.poll() is None:
                    p.send_signal(signal.SIGTERM)
                    try:
                        p.wait(15)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait(5)
        finally:
            if self.hub is not None:
                self.hub.close()
