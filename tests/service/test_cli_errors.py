"""Bad input to every CLI verb: one line on stderr, exit code 2 (1: no path), no traceback, no hang; and
SIGINT/SIGTERM during a mission stop it cleanly with a finished, indexed log."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LIMIT_S = 10.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def visnav(*args: str, timeout_s: float = LIMIT_S) -> subprocess.CompletedProcess:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True, text=True,
                          timeout=timeout_s, cwd=ROOT)
    proc.elapsed_s = time.monotonic() - t0  # type: ignore[attr-defined]
    return proc


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "typo.toml").write_text('name = "x"\n[walls\n')
    (d / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (d / "visnav.toml").write_text('[sim]\nsede = 3\n')
    return d


CASES = [
    (("run", "--nav-trials", "-3"), "--nav-trials: must be >= 0, got -3"),
    (("run", "--seed", "x"), "--seed: expected an integer >= 0, got 'x'"),
    (("run", "--world", "nosuchworld"), "unknown world 'nosuchworld'"),
    (("run", "--world", "{d}/typo.toml"), "not valid TOML"),
    (("run", "--world", "{d}/binary.toml"), "is not a text TOML file"),
    (("run", "--world", "{d}/missing.toml"), "world file not found"),
    (("run", "--config", "{d}/visnav.toml"), "sim.sede"),
    (("run", "--config", "{d}/binary.toml"), "is not a text TOML file"),
    (("run", "--zenoh-config", "{d}/missing.json5"), "cannot read Zenoh config"),
    (("secure", "init", "--dir", "/proc/visnav-secure"), "cannot write credentials in /proc/visnav-secure"),
    (("run", "--listen", "bogus"), "'bogus' is not a Zenoh endpoint"),
    (("run", "--connect", "tcp/127.0.0.1:99999"), "port 0-65535"),
    (("node", "driver", "--world", "nosuchworld"), "unknown world 'nosuchworld'"),
    (("graph", "--from", "1"), "--from and --to go together"),
    (("graph", "--timeout", "-1"), "--timeout: must be a finite number > 0"),
    (("graph", "--connect", "tcp/127.0.0.1:{port}", "--timeout", "1"), "no estimator answered"),
    (("goto", "x"), "invalid int value: 'x'"),
    (("goto", "1", "--connect", "tcp/127.0.0.1:{port}", "--timeout", "1"), "no planner answered"),
    (("replay", "{d}/missing.mcap", "--speed", "-2"), "--speed: must be a finite number >= 0"),
    (("replay", "{d}/missing.mcap", "--connect", "tcp/127.0.0.1:{port}"), "does not exist"),
    (("reoptimize", "{d}/missing.mcap"), "does not exist"),
    (("reoptimize", "{d}/typo.toml"), ""),
    (("calibrate-camera", "--world", "nosuchworld"), "unknown world 'nosuchworld'"),
    (("serve",), "the following arguments are required: --map"),
    (("serve", "--map", "{d}/nomap"), "map {d}/nomap: no such map directory"),
    (("serve", "--map", "{d}"), "map {d}: missing file manifest.json"),
    (("add-target", "--map", "{d}", "--id", "-1", "--image", "x.png"), "--id: must be >= 0, got -1"),
    (("add-target", "--map", "{d}/nomap", "--id", "4", "--image", "x.png"), "map {d}/nomap: no such map directory"),
]


@pytest.mark.parametrize("args,expect", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_one_line_and_exit_2(args, expect, bad_files):
    port = free_port()
    proc = visnav(*(a.format(d=bad_files, port=port) for a in args))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    expect = expect.format(d=bad_files)
    assert lines[0].startswith(f"visnav {args[0]}: ") and expect in lines[0], lines[0]
    assert proc.elapsed_s < LIMIT_S


def _finished_log(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def _listening_ports(pid: int) -> list:
    import psutil

    procs = [psutil.Process(pid)] + psutil.Process(pid).children(recursive=True)
    return [c.laddr for p in procs for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]


@pytest.mark.slow
def test_a_signal_while_the_nodes_start_still_stops_cleanly(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "run", "--world", "small", "--mission", "scripted",
                             "--run-dir", str(run_dir)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while not (run_dir / "run.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)  # the recorder is up, the other nodes are starting
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert err.strip().splitlines()[-1].startswith("visnav run: SIGINT: mission stopped in phase ")
    assert _finished_log(run_dir / "run.mcap") is not None


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_a_mission_stops_cleanly_with_an_indexed_log(tmp_path, sig, code):
    """`visnav run` (no bus options: it opens no port) and its children get a signal mid-mission: within 5 s it exits
    130/143, says where it stopped, leaves no child process running and the MCAP log is finished."""
    import psutil

    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "run", "--world", "small", "--nav-trials", "0",
                             "--run-dir", str(run_dir)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not (run_dir / "run.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(4.0)  # into the mission
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert _listening_ports(proc.pid) == []
        children = psutil.Process(proc.pid).children(recursive=True)
        t0 = time.monotonic()
        os.killpg(proc.pid, sig)  # to the whole group, as a terminal's Ctrl-C does
        _, err = proc.communicate(timeout=5)
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, err[-2000:]
    assert "Traceback" not in err, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"visnav run: {signal.Signals(sig).name}: mission stopped in phase ") and "run.mcap" in last
    assert not any(c.is_running() and c.status() != psutil.STATUS_ZOMBIE for c in children)
    assert _finished_log(run_dir / "run.mcap") is not None


@pytest.mark.slow
def test_a_second_system_with_the_same_robot_id_is_refused(tmp_path):
    """`visnav run` joining a bus where robot r1 already has a driver: one error line, exit 2, no hang."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    first = subprocess.Popen([sys.executable, "-m", "service.cli", "node", "driver", "--world", "small", "--listen",
                              ep], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(4.0)
        proc = visnav("run", "--world", "small", "--mission", "scripted", "--connect", ep, "--run-dir",
                      str(tmp_path / "run"), timeout_s=30)
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(10)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines()[-1].startswith(
        "visnav run: another driver is already running for robot r1 on this bus")
    assert proc.elapsed_s < LIMIT_S
