"""The progress display: under a pseudo-terminal a live line and one summary per phase, in order;
without a terminal plain lines, one per event, without control characters."""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")

# A full mission's event sequence as `service.mission.mission.run_mission` reports it (shortened).
SCRIPT = textwrap.dedent("""
    import sys, time
    from service.live.progress import ProgressDisplay

    counts = {"images": 0, "travel": 0.0}
    d = ProgressDisplay(sys.stderr, counters=lambda: (counts["images"], counts["travel"]), refresh_s=0.05)
    events = [("start", {"targets_total": 3}), ("room-estimation", {}),
              ("room-estimation", {"pair": 6, "of": 12}), ("coverage", {"stop": 1, "targets_found": 0,
              "targets_total": 3, "images_taken": 14, "covered": 0.2}),
              ("target-found", {"target_id": 2, "targets_found": 1, "targets_total": 3, "images_taken": 15}),
              ("return-to-reference", {}), ("target-found", {"target_id": 1, "targets_found": 3,
              "targets_total": 3, "images_taken": 30}), ("graph", {"edge": "1-2", "edges_done": 0}),
              ("graph", {"edge": "1-3", "edges_done": 1}), ("done", {"targets_found": 3, "targets_total": 3,
              "images_taken": 60})]
    for ev, info in events:
        counts["images"] += 5
        counts["travel"] += 1.25
        d(ev, info)
        time.sleep(0.12)
    d("edges", {"edges_ok": 3, "edges_total": 3})
    d.close()
""")
PHASES = ["room estimation done", "search done", "graph done", "finished in"]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "TERM": "xterm-256color", "COLUMNS": "160"}


def test_progress_under_a_terminal_shows_the_phases_in_order():
    pid, fd = pty.fork()
    if pid == 0:  # child: stdin/stdout/stderr are the pseudo-terminal
        os.chdir(ROOT)
        os.execve(sys.executable, [sys.executable, "-c", SCRIPT], _env())
    out = b""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            chunk = os.read(fd, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, out.decode(errors="replace")
    text = out.decode(errors="replace")
    assert "\x1b[" in text  # a live line, redrawn in place
    plain = ANSI.sub("", text).replace("\r", "\n")
    pos = [plain.find(p) for p in PHASES]
    assert all(p >= 0 for p in pos) and pos == sorted(pos), (pos, plain)
    assert "search done in" in plain and "3/3 targets" in plain
    assert re.search(r"room estimation \| targets 0/3 \| images \d+ \| [\d.]+ m \| edges 0/0 \| \d+s \| ", plain)
    assert re.search(r"graph \| targets 3/3 .*edges 1/3 \| \d+s \| ~\d+s left", plain)
    assert "finished in" in plain and "3/3 edges" in plain
    assert re.search(r"graph done in \d+s: \d+ images, [\d.]+ m, \d/3 edges driven", plain), plain


def test_progress_without_a_terminal_is_plain_lines():
    r = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=_env(), capture_output=True, text=True,
                       check=False, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "\x1b" not in r.stderr and "\r" not in r.stderr
    lines = r.stderr.splitlines()
    events = [ln for ln in lines if ln.startswith("[")]
    assert len(events) == 11  # one per event (10 mission events and the final edge count)
    assert events[0].startswith("[start] start | targets 0/3")
    assert events[-1].startswith("[edges] done | targets 3/3") and "edges 3/3" in events[-1]
    summaries = [ln for ln in lines if not ln.startswith("[")]
    assert [s.split(" in ")[0] for s in summaries] == ["room estimation done", "search done", "graph done", "finished"]


def test_the_graph_phase_counts_the_planned_edges_not_all_pairs():
    import io

    from service.live.progress import ProgressDisplay

    d = ProgressDisplay(io.StringIO())
    d("start", {"targets_total": 10})
    d("target-found", {"target_id": 1, "targets_found": 10, "targets_total": 10})
    d("graph", {"edge": "1-2", "edges_done": 0})  # no plan given: all pairs
    assert (d.state.edges_done, d.state.edges_total) == (0, 45)
    d("graph", {"edge": "2-5", "edges_done": 3, "edges_total": 15, "policy": "sparse"})
    assert (d.state.edges_done, d.state.edges_total) == (3, 15)
    d.close()
