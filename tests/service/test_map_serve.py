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
import threading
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
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stderr.readline, "")),
                                        daemon=True)
        self._reader.start()

    def wait_for(self, text: str, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(text in ln for ln in self.lines):
            assert self.proc.poll() is None, "".join(self.lines)[-3000:]
            assert time.monotonic() < deadline, f"no {text!r} within {timeout_s} s: {''.join(self.lines)[-3000:]}"
            time.sleep(0.2)

    def stop(self, ready: str = "serving map") -> tuple[int, str]:
        """SIGTERM once `ready` was printed (a signal while starting is an interrupted start, exit 143)."""
        try:
            self.wait_for(ready)
        finally:
            if self.proc.poll() is None:
                os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            self._reader.join(5)
        return self.proc.returncode, "".join(self.lines)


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


def _without_target(src: Path, dest: Path, tid: int) -> None:
    """`src`'s map as if its mission had never known target `tid`."""
    import dataclasses

    from factors.graph import TargetGraph
    from service.map_store import save_map

    s = load_map(src)
    g = TargetGraph(nodes=tuple(n for n in s.graph.nodes if n.target_id != tid),
                    edges=tuple(e for e in s.graph.edges if tid not in (e.from_id, e.to_id)))
    save_map(dest, dataclasses.replace(s, graph=g, target_images={k: v for k, v in s.target_images.items()
                                                                  if k != tid}))


def test_added_target_is_searched_for_connected_and_stored(mission_map, tmp_path):
    from service.mission.report import pose_to_frame

    full = load_map(mission_map)
    new = max(n.target_id for n in full.graph.nodes)
    m = tmp_path / "map"
    _without_target(mission_map, m, new)
    old = load_map(m).graph
    proc = _cli("add-target", "--map", str(m), "--id", str(new), "--image", str(mission_map / "targets" / f"{new}.png"))
    assert proc.returncode == 0, proc.stderr
    world = load_world(shipped_world_path("small"))
    want = pose_to_frame(world.start_pose, next((t.x, t.y, t.theta) for t in world.targets if t.target_id == new))

    serve = _Serve(m, tmp_path / "serve")
    try:
        deadline = time.monotonic() + 700
        graph = _graph(serve.ep)["answer"]["graph"]
        assert len(graph["nodes"]) == len(old.nodes)  # the stored graph while the new target is searched for
        while len(graph["nodes"]) == len(old.nodes) and time.monotonic() < deadline and serve.proc.poll() is None:
            time.sleep(5)
            graph = _graph(serve.ep)["answer"]["graph"]
    finally:
        code, err = serve.stop(ready=" targets\n")  # "map M written: N targets"
    assert code == 0 and "Traceback" not in err, err[-3000:]
    assert f"placed [{new}]" in err and f"map {m} written" in err, err[-3000:]
    from factors.graph import TargetGraph

    grown = TargetGraph.from_dict(graph)
    assert grown.nodes[:len(old.nodes)] == old.nodes and grown.edges[:len(old.edges)] == old.edges  # not redone
    n = grown.node(new)
    assert math.hypot(n.x_m - want[0], n.y_m - want[1]) < 0.1
    assert abs(math.degrees(wrap_angle(n.theta_rad - want[2]))) < 3.0
    nbrs = sorted(old_id for old_id in (x.target_id for x in old.nodes) if grown.edge(old_id, new) is not None)
    assert len(nbrs) == min(2, len(old.nodes)) and all(grown.edge(i, new).ok for i in nbrs)
    assert load_map(m).graph == grown  # written back, and a restart serves it

    again = _Serve(m, tmp_path / "serve-again")
    try:
        assert _graph(again.ep)["answer"]["graph"] == grown.to_dict()
    finally:
        code, err = again.stop()
    assert code == 0 and "searching for new target" not in err, err[-2000:]


def test_a_signal_while_placing_leaves_the_map_as_it_was(mission_map, tmp_path):
    new = max(n.target_id for n in load_map(mission_map).graph.nodes)
    m = tmp_path / "map"
    _without_target(mission_map, m, new)
    assert _cli("add-target", "--map", str(m), "--id", str(new), "--image",
                str(mission_map / "targets" / f"{new}.png")).returncode == 0
    before = _digest(m)
    serve = _Serve(m, tmp_path / "serve")
    serve.wait_for("searching for new target")
    time.sleep(2.0)  # into the relocalisation turn
    code, err = serve.stop(ready="searching for new target")
    assert code == 128 + signal.SIGTERM and "Traceback" not in err, err[-3000:]
    assert err.strip().splitlines()[-1].startswith("visnav serve: SIGTERM: stopped while starting or placing")
    assert _digest(m) == before  # nothing written
    assert sorted(x.name for x in tmp_path.iterdir()) == ["map", "serve"]  # no temporary map left


def _shifted(src: Path, dest: Path, tid: int, shift_m: float) -> None:
    """`src`'s map with target `tid` stored `shift_m` behind where its mission measured it (along its
    heading, as if that measurement had been wrong); its covariance and edges as stored."""
    import dataclasses

    from factors.graph import TargetGraph
    from service.map_store import save_map

    s = load_map(src)
    nodes = tuple(dataclasses.replace(n, x_m=n.x_m - shift_m * math.cos(n.theta_rad),
                                      y_m=n.y_m - shift_m * math.sin(n.theta_rad)) if n.target_id == tid else n
                  for n in s.graph.nodes)
    save_map(dest, dataclasses.replace(s, graph=TargetGraph(nodes=nodes, edges=s.graph.edges)))


def test_a_changed_world_session_re_measures_a_stale_edge_and_writes_the_map(mission_map, tmp_path):
    from service.mission.report import pose_to_frame

    near, far = 2, 3
    m = tmp_path / "map"
    _shifted(mission_map, m, far, 0.4)
    old = load_map(m)
    assert {near, far} <= {n.target_id for n in old.graph.nodes} and old.graph.edge(near, far).ok
    world = load_world(shipped_world_path("small"))
    want = pose_to_frame(world.start_pose, next((t.x, t.y, t.theta) for t in world.targets if t.target_id == far))
    stored_off = math.hypot(old.graph.node(far).x_m - want[0], old.graph.node(far).y_m - want[1])
    assert stored_off > 0.35

    serve = _Serve(m, tmp_path / "serve")
    try:
        serve.wait_for("serving map")
        for tid in (near, far):  # at the near target first: the goto to the far one drives the edge between
            proc = _cli("goto", str(tid), "--connect", serve.ep, "--timeout", "400", timeout=450)
            assert proc.returncode == 0, (proc.stdout, proc.stderr[-2000:])
            res = json.loads(proc.stdout)
            assert res["success"], res
        assert res["path"] == [near, far], res
        serve.wait_for(f"map {m} written", timeout_s=400)  # the re-measurement runs after the goto's answer
        graph = _graph(serve.ep)["answer"]["graph"]
    finally:
        code, err = serve.stop()
    assert code == 0 and "Traceback" not in err, err[-3000:]
    assert f"edge {near}-{far} no longer holds (ends " in err, err[-3000:]
    assert f"edge {near}-{far} re-measured: driven forth and back, target {far} moved " in err, err[-3000:]

    new = load_map(m)  # loads: the written map is a map
    from factors.graph import TargetGraph

    assert new.graph == TargetGraph.from_dict(graph)  # what the service answers is what a restart serves
    n = new.graph.node(far)
    assert math.hypot(n.x_m - want[0], n.y_m - want[1]) < 0.03  # back where the target truly stands
    assert abs(math.degrees(wrap_angle(n.theta_rad - want[2]))) < 2.0
    assert [x for x in new.graph.nodes if x.target_id != far] == [x for x in old.graph.nodes if x.target_id != far]
    assert new.graph.edge(near, far).ok and new.graph.edge(near, far) != old.graph.edge(near, far)
    [up] = new.updates
    added = f"r{len(old.keyframes) + 1}"
    assert up.edges_remeasured == (f"{near}-{far}",) and up.keyframes_added == (added,)
    assert up.log == str(tmp_path / "serve" / "run.mcap")
    assert [str(k.key) for k in new.keyframes] == [str(k.key) for k in old.keyframes] + [added]
    # the measurements are this run's, in its own log: the homings onto the far target's fresh node
    applied = [x.measurement for _, x in read_log(tmp_path / "serve" / "run.mcap").messages("/estimator/applied")]
    assert sum(str(getattr(a, "to_key", "")) == added for a in applied) >= 2

    again = _Serve(m, tmp_path / "serve-again")  # the refreshed map serves as any map
    try:
        assert _graph(again.ep)["answer"]["graph"] == new.graph.to_dict()
    finally:
        code, err = again.stop()
    assert code == 0, err[-2000:]
