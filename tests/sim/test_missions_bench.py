"""bench/missions.py plumbing on fake `visnav run` children: isolation flags, result parsing, CPU time,
the failing phase and reason of a failed or crashed run, and the summary over cameras."""

from __future__ import annotations

import json
import sys
import textwrap
from pathlib import Path

import pytest

from bench import missions

FAKE_RUN = textwrap.dedent("""
    import json, sys, pathlib
    out = pathlib.Path(sys.argv[1])

    def progress(line):  # as `visnav run` prints them: on stderr, key=values in parentheses
        print(line, file=sys.stderr, flush=True)

    print("a result line on stdout", flush=True)
    progress("[start] start | targets 0/3 | images 0 (targets_total=3)")
    progress("[room-estimation] room estimation | targets 0/3 | images 0 | 0.0 m | edges 0/0 | 1s | ? left")
    x = 0
    for i in range(300000):
        x += i * i
    if sys.argv[2] == "hang":
        import time
        progress("[target-found] search | targets 1/3 | images 12 | 2.0 m | edges 0/0 | 5s | ~1m left "
                 "(target_id=1 targets_found=1 targets_total=3 images_taken=12)")
        time.sleep(60)
    if sys.argv[2] == "crash":
        raise RuntimeError("homing diverged")
    progress("[coverage] search | targets 2/3 | images 30 | 5.1 m | edges 0/0 | 9s | ~1m left "
             "(stop=7 targets_found=2 targets_total=3 images_taken=30 covered=0.4)")
    progress("[nav-trial] navigation | targets 2/3 | images 35 | 6.0 m | edges 1/1 | 12s | ? left "
             "(trial=0 target=2 success=False)")
    progress("[nav-trial] navigation | targets 2/3 | images 40 | 7.0 m | edges 1/1 | 14s | ? left "
             "(trial=1 target=1 success=True)")
    (out / "run").mkdir(parents=True, exist_ok=True)
    (out / "run" / "summary.json").write_text(json.dumps({"ok": False, "reason": "1 of 3 targets not found",
                                                           "targets": [1, 2]}))
    (out / "result.json").write_text(json.dumps({
        "targets_total": 3, "targets_found": 2, "images_taken": 40, "camera_images": 50, "edges_total": 1,
        "edges_ok": 1, "nav_trials": 2, "nav_success_rate": 0.5, "target_pos_err_m_median": 0.02,
        "target_nees_median": 1.9}))
""")


@pytest.fixture
def fake_cli(tmp_path, monkeypatch):
    script = tmp_path / "fake_run.py"
    script.write_text(FAKE_RUN)

    def use(mode: str):
        monkeypatch.setattr(missions, "command",
                            lambda spec, out_dir: [sys.executable, str(script), str(out_dir), mode])

    return use


def test_each_run_is_isolated_on_the_bus(tmp_path):
    a = missions.command(missions.RunSpec("small", 0, "ideal", 5), tmp_path)
    b = missions.command(missions.RunSpec("small", 1, "realistic", 5), tmp_path)
    assert a[a.index("--listen") + 1] == "tcp/127.0.0.1:0"
    assert a[a.index("--robot") + 1] != b[b.index("--robot") + 1]
    assert "--calibrate-tilt" in b and "--calibrate-tilt" not in a
    assert a[a.index("--nav-trials") + 1] == "5"


def test_failed_run_names_phase_and_reason(tmp_path, fake_cli):
    fake_cli("ok")
    r = missions.run_one(missions.RunSpec("small", 0, "ideal", 2), tmp_path, timeout_s=60)
    assert r.exit_code == 0 and not r.ok
    assert (r.targets_found, r.targets_total, r.nav_successes, r.images_taken) == (2, 3, 1, 40)
    assert r.phase == "search"
    assert r.reason == ("1 of 3 targets not found (missing [3]) after 7 coverage stops; "
                        "1 of 2 navigation trials failed (targets 2)")
    assert r.cpu_s > 0 and r.cpu_ms_per_image == pytest.approx(1000 * r.cpu_s / 50, abs=0.1)


def test_crash_names_last_phase_and_the_exception(tmp_path, fake_cli):
    fake_cli("crash")
    r = missions.run_one(missions.RunSpec("small", 0, "ideal", 2), tmp_path, timeout_s=60)
    assert r.exit_code == 1 and not r.ok and r.targets_total is None
    assert r.phase == "room-estimation"
    assert r.reason == "exit code 1: RuntimeError: homing diverged"


def test_hanging_run_is_killed_and_named(tmp_path, fake_cli):
    fake_cli("hang")
    r = missions.run_one(missions.RunSpec("small", 0, "ideal", 2), tmp_path, timeout_s=2)
    assert r.exit_code is None and not r.ok and r.wall_s < 30
    assert r.phase == "target-found"
    assert r.reason == ("timeout after 2 s (last progress: [target-found] target_id=1 targets_found=1 targets_total=3 "
                        "images_taken=12 after [room-estimation]; 1/3 targets found)")


def test_summary_splits_cameras():
    def res(camera, ok, found=3, nav=2, err=0.01):
        return missions.RunResult(world="small", seed=0, camera=camera, ok=ok, exit_code=0, targets_found=found,
                                  targets_total=3, edges_ok=3, edges_total=3, nav_successes=nav, nav_trials=2,
                                  nav_trials_requested=2, target_pos_err_m_median=err, target_nees_median=2.0,
                                  images_taken=100, wall_s=10.0, cpu_ms_per_image=50.0)

    crashed = missions.RunResult(world="room", seed=1, camera="ideal", ok=False, exit_code=1, nav_trials_requested=2)
    s = missions.summarize([res("ideal", True), res("ideal", False, nav=1, err=0.03), crashed,
                            res("realistic", False, found=2, err=0.2)])
    assert (s["runs"], s["runs_ok"], s["mission_success_rate"]) == (3, 1, 0.333)
    assert s["nav_success_rate"] == 0.5  # 3 of 6 requested trials: the crashed run's two count as failed
    assert s["target_pos_err_m_median"] == 0.02 and s["edges_ok_rate"] == 1.0
    assert (s["realistic_runs"], s["realistic_runs_ok"], s["realistic_target_pos_err_m_median"]) == (1, 0, 0.2)
    assert (s["runs_all"], s["runs_ok_all"], s["wall_s_median"]) == (4, 1, 10.0)
    json.dumps(s)


def test_main_runs_the_matrix_in_parallel_and_writes_the_summary(tmp_path, fake_cli, capsys):
    fake_cli("ok")
    out = tmp_path / "m.json"
    assert missions.main(["--json", str(out), "--jobs", "2", "--worlds", "small,l_room", "--seeds", "0",
                          "--cameras", "ideal,realistic", "--nav-trials", "2", "--work-dir", str(tmp_path / "w")]) == 0
    res = json.loads(out.read_text())
    assert (res["runs"], res["realistic_runs"], res["runs_ok_all"]) == (2, 2, 0)
    assert {(r["world"], r["camera"]) for r in res["results"]} == {
        ("small", "ideal"), ("small", "realistic"), ("l_room", "ideal"), ("l_room", "realistic")}
    assert res["nav_success_rate"] == 0.5 and res["cpu_ms_per_image_median"] > 0
    printed = capsys.readouterr().out
    assert printed.count("FAIL") == 4 and "mission_success_rate" in printed


def test_a_bench_run_in_a_test_leaves_the_figures_of_record_alone(tmp_path, fake_cli):
    import bench.results

    fake_cli("ok")
    record = Path(missions.__file__).resolve().parent / "results" / "missions.json"
    before = record.read_bytes() if record.exists() else None
    assert missions.main(["--json", str(tmp_path / "m.json"), "--worlds", "small", "--seeds", "0", "--cameras",
                          "ideal", "--nav-trials", "1", "--work-dir", str(tmp_path / "w")]) == 0
    assert (bench.results.RESULTS_DIR / "missions.json").is_file()
    assert (record.read_bytes() if record.exists() else None) == before


def test_an_unwritable_work_dir_is_one_line_not_a_traceback(tmp_path, fake_cli):
    fake_cli("ok")
    blocker = tmp_path / "w"
    blocker.write_text("a file where the work directory should be")
    with pytest.raises(SystemExit) as e:
        missions.main(["--json", str(tmp_path / "m.json"), "--worlds", "small", "--seeds", "0", "--cameras",
                       "ideal", "--nav-trials", "1", "--work-dir", str(blocker)])
    assert str(e.value) == f"missions: cannot write {blocker / 'small-s0-ideal'}: Not a directory"
