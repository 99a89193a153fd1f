"""bench/sessions.py: the all-pairs vs sparse keys from mission runs, and the plan on true target poses."""

from __future__ import annotations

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
