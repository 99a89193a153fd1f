"""The relpose bench's paired bootstrap of a difference of medians (bench/relpose.py)."""


import numpy as np
import pytest

from bench import relpose as relpose_bench


def test_identical_estimators_give_a_zero_interval():
    e = np.random.default_rng(0).exponential(0.2, 600)
    lo, hi, p = relpose_bench.paired_median_diff_ci(e, e.copy(), 3, reps=300)
    assert lo == hi == 0.0 and p == 1.0


def test_a_constant_shift_is_recovered_exactly():
    e = np.random.default_rng(1).exponential(0.2, 600)
    lo, hi, p = relpose_bench.paired_median_diff_ci(e + 0.05, e, 3, reps=300)
    assert lo == pytest.approx(0.05) and hi == pytest.approx(0.05) and p == 0.0


def test_same_distribution_interval_covers_zero_and_shrinks_with_pairs():
    rng = np.random.default_rng(2)
    widths = []
    for n_pairs in (100, 1600):
        a, b = rng.exponential(0.2, 3 * n_pairs), rng.exponential(0.2, 3 * n_pairs)
        lo, hi, _ = relpose_bench.paired_median_diff_ci(a, b, 3, reps=400)
        assert lo < 0.0 < hi
        widths.append(hi - lo)
    # 16 x the pairs: about a quarter of the width (1 / sqrt(16))
    assert 0.15 < widths[1] / widths[0] < 0.4
