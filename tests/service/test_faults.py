"""bench/faults.py on one seed: injected faults leave the mission's result unchanged; no attack gets
through the secure router, and on the open loopback listener only the sniffed-id forgery does."""

from __future__ import annotations

import numpy as np
import pytest

from bench import faults


@pytest.mark.slow
def test_backend_failure_and_estimator_stall_do_not_change_the_result(tmp_path):
    ref = faults.fault_run(tmp_path, 0, "none")
    assert ref["completed"] and len(ref["errors_m"]) == 2 and max(ref["errors_m"]) < 0.1
    for kind in ("backend", "stall"):
        r = faults.fault_run(tmp_path, 0, kind)
        assert r["completed"], kind
        np.testing.assert_allclose(r["errors_m"], ref["errors_m"], atol=1e-9, err_msg=kind)


@pytest.mark.slow
def test_attacks(tmp_path):
    res = faults.attack_suite(tmp_path)
    assert set(res) == {"open_loopback/plain", "secure/plain", "secure/operator"}
    for who in ("secure/plain", "secure/operator"):
        assert not any(res[who].values()), (who, res[who])
    accepted = {k for k, v in res["open_loopback/plain"].items() if v}
    assert accepted == {"prior_forged_planner_id"}


@pytest.mark.slow
def test_a_recorder_killed_mid_mission_is_restarted_into_a_second_segment(tmp_path):
    r = faults.restart_run(tmp_path, 0, ("kill", "recorder"), event=2)
    assert r["completed"] and r["mid_mission"] and r["exit_code"] == -9 and r["restarted"], r
    assert r["segments"] == 2 and len(r["errors_m"]) == 2 and max(r["errors_m"]) < 0.1
    assert r["log_loss_s"] <= 1.0  # at most the recorder's flush period (0.5 s) was not on disk
