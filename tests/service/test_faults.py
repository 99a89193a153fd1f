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
