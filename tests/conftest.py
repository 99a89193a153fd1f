"""Test tiers: tests marked `slow` (missions, processes and routers, heavy rendered scenes) are deselected by
default (`addopts` in pyproject.toml) and run with `python -m pytest -q -m slow tests`.

Every test has the `timeout` of pyproject.toml; a slow test gets `SLOW_TIMEOUT_S` unless it sets its own.
"""

import pytest

SLOW_TIMEOUT_S = 900


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("slow") is not None and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT_S))


@pytest.fixture(autouse=True)
def _bench_results_in_tmp(tmp_path, monkeypatch):
    """A benchmark's `main` called by a test writes its envelope under the test's tmp dir, never into the
    repository's `bench/results/` (whose files are the figures of record)."""
    import bench.results

    monkeypatch.setattr(bench.results, "RESULTS_DIR", tmp_path / "bench_results")
