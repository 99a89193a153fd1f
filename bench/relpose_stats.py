"""Summaries of the relpose bench: medians, percentiles and times per estimator, the paired bootstrap
of a difference of medians against PoseLib, and the printed tables."""

from __future__ import annotations

import math

import numpy as np

from bench.relpose_estimators import (
    ESTIMATORS,
    FAIL_DEG,
    OUTLIER_RATES,
)
from frontend.geometry.crlb import efficiency_ratio

BOOTSTRAP_REPS = 2000


def summarise(timings, errors, crlb_d2, rates, tag=""):
    out = {}
    for name in ESTIMATORS:
        e = np.array(errors[tag + name])
        key = tag + name
        out[key + "_ms"] = float(np.median(timings[tag + name]))
        out[key + "_cpu_ms"] = float(np.median(timings[tag + name + "_cpu"]))
        out[key + "_rot_err_deg"] = float(np.median(e[:, 1]))
        out[key + "_rot_err_p90_deg"] = float(np.percentile(e[:, 1], 90))
        out[key + "_dir_err_deg"] = float(np.median(e[:, 0]))
        out[key + "_dir_err_p90_deg"] = float(np.percentile(e[:, 0], 90))
        out[key + "_fail_rate"] = float(np.mean((e[:, 0] >= FAIL_DEG) | (e[:, 1] >= FAIL_DEG)))
        out[key + "_crlb_ratio"] = efficiency_ratio(np.array(crlb_d2.get(tag + name, [])))
        r = np.array(rates)
        for rate in OUTLIER_RATES:
            sel = r == rate
            out[f"{key}_rot_err_deg_at_{int(rate * 100)}pct"] = float(np.median(e[sel, 1]))
            out[f"{key}_dir_err_deg_at_{int(rate * 100)}pct"] = float(np.median(e[sel, 0]))
    return out


def paired_median_diff_ci(e_a: np.ndarray, e_b: np.ndarray, per_pair: int, reps: int = BOOTSTRAP_REPS,
                          seed: int = 0) -> tuple[float, float, float]:
    """95 % interval of median(e_a) - median(e_b) and the fraction of resamples <= 0 (Efron's bootstrap).

    Resampled by pose pair (the `per_pair` evaluations of one pair, one per outlier rate, stay together), the
    same pairs for both estimators: the two medians' sampling noise, which is much larger than the ranking
    of two estimators near the same error suggests.
    """
    n = e_a.shape[0] // per_pair
    a, b = e_a[:n * per_pair].reshape(n, per_pair), e_b[:n * per_pair].reshape(n, per_pair)
    rng = np.random.default_rng(seed)
    diffs = np.empty(reps)
    for k in range(reps):
        s = rng.integers(0, n, n)
        diffs[k] = np.median(a[s]) - np.median(b[s])
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return float(lo), float(hi), float(np.mean(diffs <= 0.0))


def paired_vs_poselib(errors, tag="") -> dict:
    """`*_minus_poselib_{dir,rot}_err_deg_ci95` and `*_p_le_poselib` for ours and ours_guess."""
    out = {}
    pl = np.array(errors[tag + "poselib"])
    for name in ("ours", "ours_guess"):
        e = np.array(errors[tag + name])
        for col, q in ((0, "dir"), (1, "rot")):
            lo, hi, p = paired_median_diff_ci(e[:, col], pl[:, col], len(OUTLIER_RATES))
            out[f"{tag}{name}_minus_poselib_{q}_err_deg_ci95"] = [round(lo, 4), round(hi, 4)]
            out[f"{tag}{name}_{q}_p_le_poselib"] = round(p, 3)
    return out


def print_paired(summary, tag):
    for name in ("ours", "ours_guess"):
        k = tag + name
        print(f"{name} - poselib median (95 % bootstrap over pairs): dir "
              f"{summary[k + '_dir_err_deg'] - summary[tag + 'poselib_dir_err_deg']:+.3f} "
              f"[{summary[k + '_minus_poselib_dir_err_deg_ci95'][0]:+.3f}, "
              f"{summary[k + '_minus_poselib_dir_err_deg_ci95'][1]:+.3f}]"
              f" (<= 0 in {100 * summary[k + '_dir_p_le_poselib']:.0f} %), rot "
              f"{summary[k + '_rot_err_deg'] - summary[tag + 'poselib_rot_err_deg']:+.3f} "
              f"[{summary[k + '_minus_poselib_rot_err_deg_ci95'][0]:+.3f}, "
              f"{summary[k + '_minus_poselib_rot_err_deg_ci95'][1]:+.3f}]"
              f" (<= 0 in {100 * summary[k + '_rot_p_le_poselib']:.0f} %)")


def print_table(summary, tag, title):
    print(f"\n{title}")
    print(f"{'estimator':16s} {'ms':>8s} {'cpu ms':>8s} {'rot med':>8s} {'rot p90':>8s} {'dir med':>8s} "
          f"{'dir p90':>8s} {'fail':>6s} {'/CRLB':>6s}")
    for name in ESTIMATORS:
        k = tag + name
        print(f"{name:16s} {summary[k + '_ms']:8.2f} {summary[k + '_cpu_ms']:8.2f} {summary[k + '_rot_err_deg']:8.3f} "
              f"{summary[k + '_rot_err_p90_deg']:8.3f} {summary[k + '_dir_err_deg']:8.3f} "
              f"{summary[k + '_dir_err_p90_deg']:8.3f} {summary[k + '_fail_rate']:6.3f} "
              f"{summary.get(k + '_crlb_ratio_rendered', summary.get(k + '_crlb_ratio', math.nan)):6.2f}")
