"""`visnav serve --map` in fresh processes: the stored graph answers at once, `goto` reaches the target in the
simulator's truth, and a restart serves the same map (the map directory is not changed by serving)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service.map_store import load_map
from service.mcap_log import read_log
from service.mission.report import NAV_POS_TOL_M, NAV_YAW_TOL_DEG
from service.sim.world import load_world, shipped_world_path
from visnav.se2 import wrap_angle

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def mission_map(tmp_path_factory) -> Path:
    """One small mission (no navigation trials): its run directory holds the map."""
    run = tmp_path_factory.mktemp("mission") / "run"
    proc = _cli("run", "--world", "small", "--nav-trials", "0", "--run-dir", str(run), timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"map: {run / 'map'}" in proc.stdout
    return run / "map"


class _Serve:
    """A `visnav serve --map` child process on its own loopback port."""

    def __init__(self, map_path: Path, run_dir: Path):
        self.ep = f"tcp/127.0.0.1:{_free_port()}"
        self.run_dir = run_dir
        self.proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "--map", str(map_path),
                                      "--run-dir", str(run_dir), "--listen", self.ep],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def stop(self) -> tuple[int, str]:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return self.proc.returncode, err


def _graph(ep: str) -> dict:
    t0 = time.monotonic()
    proc = _cli("graph", "--connect", ep, "--json", "--timeout", "60")
    assert proc.returncode == 0, proc.stderr[-2000:]
    return {"answer": json.loads(proc.stdout), "wait_s": time.monotonic() - t0}


def test_serve_answers_graph_and_goto_and_a_restart_loses_nothing(mission_map, tmp_path):
    stored = load_map(mission_map)
    assert len(stored.graph.nodes) >= 2 and stored.keyframes
    before = _digest(mission_map)
    world = load_world(shipped_world_path("small"))
    truth = {int(t.target_id): (t.x, t.y, t.theta) for t in world.targets}

    first = _Serve(mission_map, tmp_path / "serve1")
    try:
        got = _graph(first.ep)
        assert got["answer"]["graph"] == stored.graph.to_dict()  # the stored graph, as it is
        assert got["answer"]["table"] == stored.graph.table()
        goal = max(n.target_id for n in stored.graph.nodes)
        proc = _cli("goto", str(goal), "--connect", first.ep, "--timeout", "400", timeout=450)
        assert proc.returncode == 0, (proc.stdout, proc.stderr[-2000:])
        res = json.loads(proc.stdout)
        assert res["success"] and res["target_id"] == goal and res["path"][-1] == goal
    finally:
        code, err = first.stop()
    assert code == 0, err[-2000:]
    assert "Traceback" not in err
    # the simulator's truth: the robot stands on the target (the report's navigation success tolerances)
    poses = [m for _, m in read_log(tmp_path / "serve1" / "run.mcap").messages("/truth/pose")]
    end = poses[-1]
    want = truth[goal]
    assert math.hypot(end.x_m - want[0], end.y_m - want[1]) <= NAV_POS_TOL_M
    assert abs(math.degrees(wrap_angle(end.theta_rad - want[2]))) <= NAV_YAW_TOL_DEG
    assert _digest(mission_map) == before  # serving wrote nothing into the map

    second = _Serve(mission_map, tmp_path / "serve2")
    try:
        again = _graph(second.ep)
        assert again["answer"]["graph"] == stored.graph.to_dict()
        p = _cli("graph", "--connect", second.ep, "--from", str(stored.graph.nodes[0].target_id), "--to", str(goal))
        assert p.returncode == 0 and f"-> {goal}" in p.stdout, p.stderr[-2000:]
    finally:
        code, err = second.stop()
    assert code == 0, err[-2000:]
    assert _digest(mission_map) == before
