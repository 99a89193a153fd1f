"""The same `visnav run` twice gives the same result.json (apart from wall time and paths)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow

VARIES = {"wall_s", "log"}


def _run(run_dir) -> dict:
    proc = subprocess.run([sys.executable, "-m", "service.cli", "run", "--world", "small", "--nav-trials", "1",
                           "--run-dir", str(run_dir)], capture_output=True, text=True, timeout=850)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads((run_dir / "result.json").read_text())


def test_two_runs_with_the_same_arguments_give_the_same_result(tmp_path):
    a, b = _run(tmp_path / "a"), _run(tmp_path / "b")
    assert a["targets_found"] == a["targets_total"] == 3
    assert {k: v for k, v in a.items() if k not in VARIES} == {k: v for k, v in b.items() if k not in VARIES}
