"""Secure deployment: `visnav secure init` credentials, a real Zenoh router with the generated default-deny
ACL, roles connecting with their certificate and password; peers without (or with wrong) credentials and
roles writing keys that are not theirs get nothing through."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from factors import measurements as fm
from service import messages as m
from service.bus import Bus, BusError
from service.config import BusSettings
from service.secure import ROLES, SecureError, config_for, init_secure_dir

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond, timeout_s=5.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    d = tmp_path_factory.mktemp("secure") / "creds"
    port = free_port()
    proc = subprocess.run([sys.executable, "-m", "service.cli", "secure", "init", "--dir", str(d), "--router",
                           f"tls/localhost:{port}"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    router = Bus("r1", BusSettings(zenoh_config=str(config_for(d, "router"))))  # mode router, TLS + ACL
    yield d, port
    router.close()


def role_bus(d: Path, role: str) -> Bus:
    return Bus("r1", BusSettings(zenoh_config=str(config_for(d, role))))


def test_init_writes_private_credentials_for_every_role(deployment):
    d, _ = deployment
    for role in ROLES:
        assert (d / f"{role}.pem").is_file() and (d / f"{role}.key").stat().st_mode & 0o077 == 0
    users = dict(line.split(":", 1) for line in (d / "users.txt").read_text().splitlines())
    assert set(users) == set(ROLES) and len(set(users.values())) == len(ROLES)
    acl = json.loads((d / "router.json5").read_text())["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    with pytest.raises(SecureError, match="already holds credentials"):
        init_secure_dir(d)
    with pytest.raises(SecureError, match="no credentials for role planner"):
        config_for(d.parent / "nowhere", "planner")


def test_only_the_planner_commands_and_only_known_roles_get_through(deployment):
    from service.nodes.estimator import EstimatorNode

    d, port = deployment
    est_bus, pl_bus, op_bus = role_bus(d, "estimator"), role_bus(d, "planner"), role_bus(d, "operator")
    plain = Bus("r1", BusSettings(connect=(f"tcp/127.0.0.1:{port}",)))  # no TLS, no password
    try:
        est = EstimatorNode(est_bus.node("estimator"), publish_estimates=False)
        seen = []
        watcher = est_bus.node("watcher")
        watcher.subscribe("cmd", lambda k, c: seen.append(c.publisher), m.Command)
        time.sleep(0.5)
        cov = np.diag([1e-6, 1e-6, 1e-7])
        for bus, name in ((op_bus, "operator"), (plain, "plain"), (pl_bus, "planner")):
            node = bus.node(name)
            node.publisher("cmd").send(m.Command, command_id=1, kind=m.CommandKind.MOVE, dist_m=0.5)
            node.publisher("meas/mission").send(
                m.MeasurementMsg, pose_index=0, measurement=fm.PoseCoincidence(fm.robot(0), fm.REFERENCE, 0, 0, 0, cov))
        assert wait_until(lambda: len(seen) >= 1 and len(est.applied) >= 1)
        time.sleep(0.5)
        assert [p.split("-")[0] for p in seen] == ["planner"]  # the operator's and the plain peer's were denied
        assert len(est.applied) == 1 and est.commands[1].publisher.startswith("planner")
        # the operator may read the graph; the plain peer reaches nothing
        assert json.loads(op_bus.query("graph", timeout_s=5)[0])["graph"]["nodes"] == []
        assert plain.query("graph", timeout_s=1) == [] and plain.alive() == {"plain"}  # only itself
        assert "estimator" in op_bus.alive()
        # the operator cannot pose as the planner (the driver obeys the planner that claimed the robot)
        forged = op_bus.session.liveliness().declare_token("visnav/r1/alive/planner/0-planner-forged")
        time.sleep(0.3)
        assert est_bus.instances("planner") == set()
        forged.undeclare()
        est.close()
    finally:
        for b in (plain, op_bus, pl_bus, est_bus):
            b.close()


def test_wrong_password_or_missing_certificate_is_a_clear_error(deployment, tmp_path):
    d, _ = deployment
    cfg = json.loads(config_for(d, "operator").read_text())
    cfg["transport"]["auth"]["usrpwd"]["password"] = "guess"
    (tmp_path / "wrong.json5").write_text(json.dumps(cfg))
    with pytest.raises(BusError, match="refused this process's credentials"):
        Bus("r1", BusSettings(zenoh_config=str(tmp_path / "wrong.json5")))
    cfg = json.loads(config_for(d, "operator").read_text())
    del cfg["transport"]["link"]["tls"]["connect_certificate"], cfg["transport"]["link"]["tls"]["connect_private_key"]
    (tmp_path / "nocert.json5").write_text(json.dumps(cfg))
    with pytest.raises(BusError, match="refused this process's credentials"):
        Bus("r1", BusSettings(zenoh_config=str(tmp_path / "nocert.json5")))


@pytest.mark.parametrize("args,expect", [
    (("graph", "--secure-dir", "{d}/../nowhere"), "no credentials for role operator"),
    (("graph", "--role", "planner"), "--role needs --secure-dir"),
    (("graph", "--secure-dir", "{d}", "--role", "pilot"), "invalid choice: 'pilot'"),
    (("run", "--listen", "tcp/0.0.0.0:7447"), "refusing to listen on tcp/0.0.0.0:7447 without credentials"),
])
def test_secure_cli_errors_are_one_line(deployment, args, expect):
    d, _ = deployment
    proc = subprocess.run([sys.executable, "-m", "service.cli", *(a.format(d=d) for a in args)], capture_output=True,
                          text=True, timeout=10, cwd=ROOT)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert expect in proc.stderr and "Traceback" not in proc.stderr


def test_operator_cli_reads_the_graph_through_the_router(deployment, tmp_path):
    """The operator's four files copied to another directory (a laptop) are enough for `visnav graph`."""
    import shutil

    from service.nodes.estimator import EstimatorNode

    d, _ = deployment
    laptop = tmp_path / "laptop"
    laptop.mkdir()
    for name in ("ca.pem", "operator.pem", "operator.key", "operator.json5"):
        shutil.copy(d / name, laptop / name)
    est_bus = role_bus(d, "estimator")
    try:
        est = EstimatorNode(est_bus.node("estimator"), publish_estimates=False)
        proc = subprocess.run([sys.executable, "-m", "service.cli", "graph", "--secure-dir", str(laptop), "--json",
                               "--timeout", "5"], capture_output=True, text=True, timeout=30, cwd=ROOT)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert json.loads(proc.stdout)["graph"]["nodes"] == []
        est.close()
    finally:
        est_bus.close()


@pytest.mark.slow
def test_a_mission_runs_with_every_node_in_its_own_role_process(deployment, tmp_path):
    """The ACL is complete: recorder, driver, estimator and planner, each a process with its own
    credentials behind the router, run the scripted mission to the same graph as the embedded default."""
    from service.config import ServiceConfig
    from service.mcap_log import read_log
    from service.nodes.runner import spawn_node

    d, _ = deployment
    base = ServiceConfig(log_dir=str(tmp_path)).with_overrides(**{"sim.world": "small", "recorder.flush_period_s": 0.1})
    cfg = lambda role: base.with_overrides(**{"bus.zenoh_config": str(config_for(d, role))})  # noqa: E731
    procs = {}
    result = tmp_path / "planner.json"
    try:
        for name in ("recorder", "driver", "estimator"):
            procs[name] = spawn_node(name, cfg(name),
                                     log_path=str(tmp_path / "run.mcap") if name == "recorder" else None)
        for name, (p, ready, _) in procs.items():
            assert ready.wait(60), f"{name} exit code {p.exitcode}"
        time.sleep(0.3)
        procs["planner"] = spawn_node("planner", cfg("planner"), mission="scripted", result_path=str(result))
        assert wait_until(lambda: result.exists() or not procs["planner"][0].is_alive(), 90)
        summary = json.loads(result.read_text())
    finally:
        for name in ("planner", "driver", "estimator", "recorder"):
            if name in procs:
                p, _, stop = procs[name]
                stop.set()
                p.join(10)
                if p.is_alive():
                    p.terminate()
                    p.join(5)
    assert summary["targets"] == [1, 2]
    edges = summary["graph"]["edges"]
    assert [(e["from"], e["to"], e["status"]) for e in edges] == [(1, 2, "ok")]
    counts = read_log(tmp_path / "run.mcap").counts()
    assert counts["visnav/r1/cmd"] == counts["visnav/r1/odometry"] + counts["visnav/r1/camera/capture"]
