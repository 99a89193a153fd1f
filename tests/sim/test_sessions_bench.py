"""bench/sessions.py and bench/map_sessions.py: the all-pairs vs sparse keys, the plan on true target poses, the
changed-world files of later sessions, the session keys; slow: one served session."""

from __future__ import annotations

import pytest

from bench import sessions
from bench.missions import RunResult


def _run(policy: str, travel: float, nav: int, trials: int = 5, edges: int = 6) -> RunResult:
    return RunResult(world="room", seed=0, camera="ideal", ok=True, exit_code=0, targets_found=4, targets_total=4,
                     edges_ok=edges, edges_total=edges, edge_policy=policy, graph_travel_m=travel,
                     nav_successes=nav, nav_trials=trials, nav_trials_requested=trials)


def test_the_comparison_keys_average_travel_and_pool_the_trials():
    keys = sessions.summarize_edges({"sparse": [_run("sparse", 20.0, 5, edges=5), _run("sparse", 30.0, 3, edges=5)],
                                     "all_pairs": [_run("all", 100.0, 5), _run("all", 60.0, 4)]})
    assert keys["sparse_graph_travel_m"] == 25.0 and keys["all_pairs_graph_travel_m"] == 80.0
    assert keys["sparse_nav_success_rate"] == 0.8 and keys["all_pairs_nav_success_rate"] == 0.9
    assert keys["sparse_edges_driven"] == 5.0 and keys["sparse_over_all_graph_travel"] == 0.312


def test_a_crashed_run_counts_its_trials_as_failed_and_has_no_travel():
    crashed = RunResult(world="room", seed=1, camera="ideal", ok=False, exit_code=1, nav_trials_requested=5)
    keys = sessions.summarize_edges({"sparse": [_run("sparse", 20.0, 5), crashed], "all_pairs": []})
    assert keys["sparse_nav_success_rate"] == 0.5 and keys["sparse_graph_travel_m"] == 20.0
    assert keys["all_pairs_graph_travel_m"] is None and keys["sparse_over_all_graph_travel"] is None


def test_on_the_corridors_true_poses_the_sparse_plan_drives_under_0_4_of_the_travel():
    keys = sessions.truth_edge_figures("corridor")
    assert keys["corridor_truth_targets"] == 11 and keys["corridor_truth_all_pairs_edges"] == 55
    assert 11 <= keys["corridor_truth_sparse_edges"] <= 22
    assert keys["corridor_truth_sparse_over_all_travel"] <= sessions.TRAVEL_RATIO_TARGET
    assert keys["corridor_truth_sparse_travel_m"] < keys["corridor_truth_all_pairs_travel_m"]


def test_a_session_k_world_has_exactly_the_first_k_minus_1_change_kinds(tmp_path):
    from bench import map_sessions as ms
    from service.sim.world import load_world

    paths = ms.write_session_worlds("small", tmp_path)
    assert [p.name for p in paths] == [f"small-session{k}.toml" for k in range(1, 5)]
    base = load_world(paths[0])
    for k, p in enumerate(paths, start=1):
        w = load_world(p)  # loads: the texture files are found through the link
        assert tuple(c.kind for c in w.changes) == ms.CHANGE_KINDS[:k - 1]
        assert len(w.targets) == len(base.targets) == 3 and len(w.obstacles) == len(base.obstacles)
        assert w.with_changes().lighting_gain == (0.85 if k >= 2 else 1.0)


def test_a_kind_the_world_lacks_is_written_and_the_others_are_kept_as_shipped(tmp_path):
    from bench import map_sessions as ms
    from service.sim.world import load_world, shipped_world_path

    src = shipped_world_path("l_room")  # retexture box, lighting: no moved obstacle
    assert "move_obstacle" not in {c.kind for c in load_world(src).changes}
    _, blocks = ms.split_changes(src.read_text())
    assert [b.kind for b in blocks] == [c.kind for c in load_world(src).changes]
    paths = ms.write_session_worlds("l_room", tmp_path)
    w = load_world(paths[3])
    assert tuple(c.kind for c in w.changes) == ms.CHANGE_KINDS
    moved = next(c for c in w.changes if c.kind == "move_obstacle")
    ob = next(o for o in w.obstacles if o.name == moved.obstacle)
    assert moved.center == (round(ob.center[0] + 0.2, 3), round(ob.center[1], 3))
    assert "no such change" in paths[3].read_text()


def test_the_session_keys_count_missing_trials_as_failed():
    from bench import map_sessions as ms

    def trial(ok, reloc, goto):
        return ms.Trial(1, ok, ok, "reached", 0.01, 0.5, goto, reloc)

    s1 = ms.SessionResult(1, (), "w1", 0.2,
                          trials=[trial(True, 10.0, 30.0), trial(True, 12.0, 40.0), trial(True, 14.0, 50.0)])
    s2 = ms.SessionResult(2, ("lighting",), "w2", 0.4, trials=[trial(True, 20.0, 60.0)], error="RuntimeError: x",
                          edges_remeasured=1)
    keys = ms.summarize_sessions([s1, s2], 3)
    assert keys["sessions"] == 2 and keys["nav_success_rate_session1"] == 1.0
    assert keys["nav_success_rate_session2"] == 0.333 and keys["relocalise_s_median"] == 13.0
    assert keys["goto_s_median"] == 45.0 and keys["map_load_s"] == 0.3 and keys["edges_remeasured"] == 1
    assert keys["edges_stale_detected"] == 0


@pytest.mark.slow
def test_a_session_after_three_change_kinds_navigates_on_the_stored_map(tmp_path):
    import subprocess
    import sys

    from bench import map_sessions as ms

    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "service.cli", "run", "--world", "small", "--nav-trials", "0",
                           "--run-dir", str(run), "--listen", "tcp/127.0.0.1:0"], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    world = ms.write_session_worlds("small", tmp_path / "worlds")[3]
    res = ms.run_session(4, run / "map", world, 2, 0, tmp_path / "session4")
    assert res.error == "" and res.changes_applied == 3 and res.map_load_s < ms.MAP_LOAD_TARGET_S
    assert [t.success for t in res.trials] == [True, True]  # the simulator's truth
    assert all(t.relocalise_s is not None and t.relocalise_s <= t.goto_s for t in res.trials)
    assert (tmp_path / "session4" / "run.mcap").stat().st_size > 0  # the session's own log


def test_the_recorded_command_shows_output_locations_as_placeholders():
    from bench.results import command_line

    argv = ["--sessions-only", "--json", "/tmp/s.json", "--work-dir", "/work/runs", "--seeds", "2"]
    assert command_line("sessions", argv) == \
        "python -m bench.sessions --sessions-only --json OUT --work-dir DIR --seeds 2"
    assert command_line("sessions", ["--json=/tmp/s.json", "--work-dir=/w"]) == \
        "python -m bench.sessions --json=OUT --work-dir=DIR"


def test_edges_only_keeps_the_session_figures_and_command_of_the_last_run(monkeypatch, tmp_path):
    prev = {"figures": {"nav_success_rate_session1": 1.0, "map_load_s": 0.07, "sparse_graph_travel_m": 99.0},
            "command": "python -m bench.sessions --world cluttered --quick --json OUT ; "
                       "python -m bench.sessions --sessions-only --json OUT"}
    written = {}
    monkeypatch.setattr(sessions, "_previous_envelope", lambda: prev)
    monkeypatch.setattr(sessions, "truth_edge_figures", lambda world: {f"{world}_truth_targets": 11})
    monkeypatch.setattr(sessions, "edge_comparison", lambda *a, **k: (
        {"sparse_graph_travel_m": 40.0, "all_pairs_graph_travel_m": 200.0, "sparse_nav_success_rate": 1.0,
         "all_pairs_nav_success_rate": 1.0}, []))
    monkeypatch.setattr(sessions, "session_part", lambda *a, **k: pytest.fail("--edges-only ran the sessions"))
    monkeypatch.setattr(sessions, "write_result",
                        lambda name, command, figures, hl: written.update(command=command, figures=figures, hl=hl))
    assert sessions.main(["--edges-only", "--json", str(tmp_path / "s.json"), "--work-dir", str(tmp_path)]) == 0
    assert written["command"] == ("python -m bench.sessions --edges-only --json OUT --work-dir DIR ; "
                                  "python -m bench.sessions --sessions-only --json OUT")
    f = written["figures"]
    assert f["nav_success_rate_session1"] == 1.0 and f["map_load_s"] == 0.07  # the last sessions' figures stay
    assert f["sparse_graph_travel_m"] == 40.0 and f["corridor_truth_targets"] == 11  # the new comparison's
    assert written["hl"].ours == 40.0 and written["hl"].peer == 200.0


def test_the_only_flags_exclude_each_other(capsys):
    assert sessions.main(["--edges-only", "--sessions-only", "--json", "/dev/null"]) == 2
    assert "exclude each other" in capsys.readouterr().err
