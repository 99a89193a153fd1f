"""`visnav report LOG`: the run report rebuilt from a log, a truncated one included."""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from service.cli import main
from service.config import ServiceConfig
from service.live.log_report import LogReportError, report_from_log, result_from_log
from service.mcap_log import read_log
from service.messages import CameraImage, Odometry
from service.nodes.runner import publish_room_map, run_all
from service.recorder import McapRecorder
from tests.service.test_live_grid import room_and_coverage


@pytest.fixture(scope="module")
def scripted_log(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("report")
    cfg = ServiceConfig(log_dir=str(tmp)).with_overrides(**{"recorder.flush_period_s": 0.1, "sim.world": "small",
                                                           "recorder.chunk_size_bytes": 64 * 1024})
    return Path(run_all(cfg, mission="scripted", run_dir=tmp / "run").log_path)


def test_report_of_a_scripted_log_counts_what_the_log_holds(scripted_log, tmp_path, capsys):
    assert main(["report", str(scripted_log), "--out", str(tmp_path / "rep")]) == 0
    assert capsys.readouterr().out.strip() == f"report: {tmp_path / 'rep' / 'report.md'}"
    met = json.loads((tmp_path / "rep" / "result.json").read_text())
    c = read_log(scripted_log)
    captures = [m for t, m in c.messages("/camera/capture")]
    travel = sum(abs(m.dist_m) for _, m in c.messages("/odometry") if isinstance(m, Odometry))
    assert met["images_taken"] == len(captures) == 5 and all(isinstance(m, CameraImage) for m in captures)
    assert met["travel_m"] == pytest.approx(travel, abs=1e-3) and travel == pytest.approx(2.0, abs=0.05)
    assert (met["targets_found"], met["edges_ok"], met["edges_total"]) == (2, 1, 1)
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "1 of 3 targets not found" in md and "2/3 targets, 5 images" in md and "1→2" in md
    assert {"map.png", "trajectory.png"} <= {p.name for p in (tmp_path / "rep").iterdir()}


def test_truncated_log_gives_a_report_and_says_so_once(scripted_log, tmp_path, capsys):
    data = scripted_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    n = len(read_log(cut).records)
    assert 0 < n < len(read_log(scripted_log).records)
    capsys.readouterr()
    assert main(["report", str(cut), "--out", str(tmp_path / "rep")]) == 0
    err = capsys.readouterr().err
    assert err.count("truncated") == 1 and f"log truncated after {n} messages" in err
    assert (tmp_path / "rep" / "report.md").is_file()
    met = json.loads((tmp_path / "rep" / "result.json").read_text())
    assert met["log_truncated_after_messages"] == n


def test_unreadable_logs_fail_with_one_line(tmp_path, scripted_log, capsys):
    assert main(["report", str(tmp_path / "nope.mcap")]) == 2
    err = capsys.readouterr().err
    assert re.fullmatch(r"visnav report: log .*nope.mcap does not exist\n", err), err
    head = tmp_path / "head.mcap"
    head.write_bytes(scripted_log.read_bytes()[:40])  # the magic and part of the header: no message
    assert main(["report", str(head)]) == 2
    assert capsys.readouterr().err == "visnav report: the log holds no complete message\n"


def test_room_map_in_the_log_comes_back_in_the_report(tmp_path):
    room, cov, _ = room_and_coverage()
    rec = McapRecorder(tmp_path / "run.mcap")
    publish_room_map(SimpleNamespace(recorder=SimpleNamespace(recorder=rec),
                                     bus=SimpleNamespace(key=lambda s: f"visnav/r1/{s}")),
                     room, cov)
    rec.close()
    res, _ = result_from_log(read_log(tmp_path / "run.mcap"))
    np.testing.assert_array_equal(res.room.free, room.free)
    np.testing.assert_allclose(res.room.walls, room.walls)
    np.testing.assert_allclose(res.coverage_xy_fraction[room.free], cov[room.free], atol=1e-6)
    assert res.coverage_fraction == pytest.approx(np.nanmean(cov), abs=1e-6)
    rep = report_from_log(tmp_path / "run.mcap", tmp_path / "rep")
    assert (tmp_path / "rep" / "coverage.png").is_file() and rep.metrics["targets_found"] == 0


def test_an_empty_log_is_refused():
    with pytest.raises(LogReportError, match="no complete message"):
        result_from_log(SimpleNamespace(records=[], metadata={}))


def test_a_log_whose_world_is_not_here_gives_a_report_without_truth(tmp_path, caplog):
    from service.live.log_report import _truth

    facts = {"config": {"sim": {"world": "/nowhere/else.toml"}}, "truth": {0: (0.0, 0.0, 0.0)}, "ref_index": 0}
    assert _truth(facts) is None
    assert "the log's world '/nowhere/else.toml' does not load here" in caplog.text
