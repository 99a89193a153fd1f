"""PROSAC (Chum & Matas, CVPR 2005) and plain RANSAC, generic over a batched minimal solver (seed slide 15).

The thesis selects its samples with PROSAC because SIFT matches come with a
quality order. This module knows nothing about geometry: a `SacProblem` gives
the sample size, a batched solver (K samples -> candidate models and the
sample each came from) and a squared-residual function (M models -> (M, N)).
The data are assumed sorted best-first (index 0 = best match).

PROSAC details as in the paper:
- growth function: T_N samples of RANSAC drawn from the top-n subsets, T_{n+1} =
  T_n (n + 1) / (n + 1 - m), T'_{n+1} = T'_n + ceil(T_{n+1} - T_n); sample t
  draws u_n plus m-1 points of the top n-1 while t <= T'_n, else m of the top n.
- termination: the smallest-k_n subset size n* among those whose inlier count
  passes the non-randomness test (binomial tail, normal approximation, with
  probability `nonrandom_beta` that an outlier supports a wrong model and
  significance `nonrandom_psi`), where k_n = log(1-eta)/log(1-P_n) is the
  maximality bound with P_n = prod_j (I_n - j)/(n - j).
Added guard (`full_set_confidence`): never stop before the plain-RANSAC sample
count for the best model's inlier ratio over all data at a lower confidence.
Hypotheses are generated and scored in batches (8, 16, ... up to `batch_size`; numpy); the
termination test runs after each batch, so up to one batch more than the
sequential algorithm may be drawn.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

log = logging.getLogger(__name__)


class Sampler(enum.Enum):
    PROSAC = "prosac"
    RANSAC = "ransac"


class SacProblem(Protocol):
    sample_size: int
    num_data: int

    def solve(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, m) sample indices -> (models (M, P), owner (M,) sample row of each model)."""
        ...

    def residuals_sq(self, models: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """(M, P) models -> (M, N) squared residuals (or (M, len(idx)) on data `idx`; threshold units squared)."""
        ...


@dataclass(frozen=True)
class SacConfig:
    """Sampling consensus options.

    threshold: inlier threshold on |residual| (problem units).
    confidence: eta, probability of having drawn an all-inlier sample at termination.
    """

    threshold: float
    sampler: Sampler = Sampler.PROSAC
    max_iterations: int = 1000
    min_iterations: int = 0
    confidence: float = 0.999
    batch_size: int = 64
    prosac_t_n: int = 0          # T_N of the growth function; 0 = max_iterations (reaches all data by then)
    nonrandom_beta: float = 0.05
    nonrandom_psi_z: float = 1.645   # one-sided normal quantile of the significance psi = 0.05
    # PROSAC guard: also draw at least the RANSAC number of samples for the best model's inlier ratio
    # over ALL data at this (lower) confidence; protects against a structured wrong consensus at the
    # top of the quality order (measured on rendered views: n* = 7 stopped on a 22 % wrong model)
    full_set_confidence: float = 0.95
    # preemptive scoring: hypotheses are first scored on `preempt_size` random data, the best
    # `preempt_keep` of each batch on all (0 = off); a speed-up only when N > 2 * preempt_size
    preempt_size: int = 128
    preempt_keep: int = 4
    seed: int = 0


@dataclass(frozen=True)
class SacResult:
    """Best model found (None when no hypothesis was valid) and its inliers."""

    model: np.ndarray | None
    inlier_mask: np.ndarray
    num_inliers: int
    iterations: int
    num_hypotheses: int
    subset_size: int
    reason: str = ""
    extra: dict = field(default_factory=dict)


def _draw(rng: np.random.Generator, lims: np.ndarray, forced: np.ndarray, m: int) -> np.ndarray:
    """(K, m) distinct indices: row k draws from [0, lims[k]); forced[k] >= 0 fixes the last column."""
    K = lims.shape[0]
    lim_rand = np.where(forced >= 0, lims - 1, lims)
    out = np.empty((K, m), dtype=np.int64)
    rows = np.arange(K)
    for _ in range(100):
        u = (rng.random((rows.size, m)) * lim_rand[rows, None]).astype(np.int64)
        u[:, -1] = np.where(forced[rows] >= 0, forced[rows], u[:, -1])
        out[rows] = u
        s = np.sort(u, axis=1)
        dup = np.any(s[:, 1:] == s[:, :-1], axis=1)
        rows = rows[dup]
        if rows.size == 0:
            break
    return out


def _nonrandom_min(n: np.ndarray, m: int, beta: float, z: float) -> np.ndarray:
    mu = (n - m) * beta
    sd = np.sqrt(np.maximum((n - m) * beta * (1.0 - beta), 0.0))
    return m + mu + z * sd


def _k_for(p: np.ndarray, eta: float) -> np.ndarray:
    p = np.clip(p, 0.0, 1.0)
    with np.errstate(divide="ignore"):
        k = np.where(p >= 1.0, 1.0, np.where(p <= 0.0, np.inf, math.log(1.0 - eta) / np.log1p(-p)))
    return k


def _k_scalar(p: float, eta: float) -> float:
    if p >= 1.0:
        return 1.0
    if p <= 0.0:
        return math.inf
    return math.log(1.0 - eta) / math.log1p(-p)


def prosac_schedule(N: int, m: int, config: SacConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n = m..N, growth function T'_n, non-randomness minima I_min(n)), all (N - m + 1,), shared (do not modify).

    T_n = T_N C(n, m) / C(N, m) and T'_m = 1, T'_{n+1} = T'_n + ceil(T_{n+1} - T_n); sample t uses
    the top n(t) = min{n : T'_n >= t} (Chum & Matas 2005). Cached per (N, m, T_N, beta, z).
    """
    return _schedule(int(N), int(m), float(config.prosac_t_n or config.max_iterations), float(config.nonrandom_beta),
                     float(config.nonrandom_psi_z))


@functools.lru_cache(maxsize=256)
def _schedule(N: int, m: int, T_N: float, beta: float, z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ns_all = np.arange(m, N + 1, dtype=float)
    Tn_all = T_N * np.ones_like(ns_all)
    for i in range(m):
        Tn_all *= (ns_all - i) / (N - i)
    Tp_all = np.concatenate([[1.0], 1.0 + np.cumsum(np.ceil(np.diff(Tn_all)))])
    return ns_all, Tp_all, _nonrandom_min(ns_all, m, beta, z)


def run_sac_2pt_compiled(xa: np.ndarray, xb: np.ndarray, D: np.ndarray, F: np.ndarray, config: SacConfig) -> SacResult:
    """`run_sac` of the closed-form planar 2-point solver as one compiled loop (`kernels.prosac_2pt`).

    xa, xb: (N, 2) normalised coordinates; D, F: their `SampsonData` rows. Same sampling schedule,
    termination and scoring as `run_sac` with `solve_2pt_closed`; one sample per step (no batches)
    and preemption by a count margin on the fixed subset instead of the top-k of a batch.
    """
    from . import kernels

    N, m = int(xa.shape[0]), 2
    empty = np.zeros(N, dtype=bool)
    if N < m:
        return SacResult(None, empty, 0, 0, 0, N, reason=f"too few data ({N} < {m})")
    _, Tp_all, i_min = prosac_schedule(N, m, config)
    model, mask, count, it, hyps, n_star, found = kernels.prosac_2pt(
        np.ascontiguousarray(xa), np.ascontiguousarray(xb), D, F, float(config.threshold),
        config.sampler is Sampler.PROSAC, int(config.max_iterations), int(config.min_iterations),
        float(config.confidence), float(config.full_set_confidence), Tp_all, i_min, int(config.preempt_size or 0),
        int(config.seed), int(config.batch_size))
    if not found:
        return SacResult(None, empty, 0, it, hyps, N, reason="no valid hypothesis from any sample")
    return SacResult(model, mask, int(count), int(it), int(hyps), int(n_star))


def run_sac(problem: SacProblem, config: SacConfig) -> SacResult:
    """Run PROSAC or RANSAC on `problem` (data sorted best-first for PROSAC)."""
    N, m = int(problem.num_data), int(problem.sample_size)
    empty = np.zeros(N, dtype=bool)
    if N < m:
        return SacResult(None, empty, 0, 0, 0, N, reason=f"too few data ({N} < {m})")
    rng = np.random.default_rng(config.seed)
    thr = float(config.threshold)
    thr2 = thr * thr
    eta = float(config.confidence)
    prosac = config.sampler is Sampler.PROSAC
    max_it = int(config.max_iterations)

    ns_all, Tp_all, i_min = prosac_schedule(N, m, config)
    n = m
    n_star = N
    grow_cap = N  # the sampling set grows up to n* (paper), or to N while the guard is what runs
    k_max = float(max_it)

    ns = ns_all
    # (ns - q) for the maximality product P_n = prod_q (I_n - q) / (n - q)
    inv_nsq = [1.0 / (ns - q) for q in range(m)]

    best_key = -np.inf
    best_model = None
    best_mask = empty
    best_count = 0
    t = 0
    hyps = 0
    batches = 0
    preempt_idx = None
    if config.preempt_size and N > 2 * config.preempt_size:
        preempt_idx = np.sort(rng.choice(N, config.preempt_size, replace=False))
    inv_thr2 = 1.0 / thr2
    while t < min(k_max, max_it) or t < config.min_iterations:
        # small first batches: with a good quality order PROSAC often terminates after a few samples
        K = int(min(config.batch_size, 8 << min(batches, 10), max(1, max_it - t)))
        batches += 1
        if prosac:
            t_j = np.arange(t + 1, t + K + 1, dtype=float)
            k_idx = np.minimum(np.searchsorted(Tp_all, t_j, side="left"), grow_cap - m)
            lims = k_idx + m
            forced = np.where(t_j <= Tp_all[k_idx], lims - 1, -1)
            n = int(lims[-1])
        else:
            lims = np.full(K, N, dtype=np.int64)
            forced = np.full(K, -1, dtype=np.int64)
        samples = _draw(rng, lims, forced, m)
        t += K
        models, _owner = problem.solve(samples)
        if models.shape[0] == 0:
            if t >= max_it:
                break
            continue
        hyps += models.shape[0]
        if preempt_idx is not None and models.shape[0] > config.preempt_keep:
            # score every hypothesis on a fixed random subset, only the most promising on all data
            cs = (problem.residuals_sq(models, preempt_idx) < thr2).sum(axis=1)
            keep = np.argpartition(-cs, config.preempt_keep - 1)[:config.preempt_keep]
            models = models[keep]
        # soft score s = 1 - r^2 / thr^2 of the inliers (s > 0 <=> r^2 < thr^2); key = count + sum(s) / (N + 1)
        sc = problem.residuals_sq(models)
        sc *= -inv_thr2
        sc += 1.0
        np.maximum(sc, 0.0, out=sc)
        inl = sc > 0.0
        counts = inl.sum(axis=1)
        key = counts + sc.sum(axis=1) / (N + 1.0)
        j = int(np.argmax(key))
        if key[j] > best_key:
            best_key = float(key[j])
            best_model = models[j].copy()
            best_mask = inl[j]
            best_count = int(counts[j])
            # termination bounds from the new best
            if prosac:
                I_n = np.cumsum(best_mask)[m - 1:].astype(float)  # inliers among the top n, n = m..N
                P = np.clip((I_n - 0.0) * inv_nsq[0], 0.0, 1.0)
                for q in range(1, m):
                    P *= np.clip((I_n - q) * inv_nsq[q], 0.0, 1.0)
                valid = I_n >= i_min
                if valid.any():
                    # k_n = log(1 - eta) / log(1 - P_n): smallest where P_n is largest (monotone)
                    pv = np.where(valid, P, -1.0)
                    idx = int(np.argmax(pv))
                    kv_idx = _k_scalar(float(P[idx]), eta)
                    n_star = int(ns[idx])
                    k_full = 0.0
                    if config.full_set_confidence > 0:
                        k_full = _k_scalar((best_count / N) ** m, config.full_set_confidence)
                    k_max = min(float(max_it), max(kv_idx, k_full))
                    grow_cap = N if k_full > kv_idx else n_star
            else:
                w = best_count / N
                k_max = min(float(max_it), _k_scalar(w ** m, eta))
    if best_model is None:
        return SacResult(None, empty, 0, t, hyps, n, reason="no valid hypothesis from any sample")
    return SacResult(best_model, best_mask, best_count, t, hyps, n_star if prosac else N)


@dataclass
class CallableProblem:
    """Adapter: a `SacProblem` from two callables."""

    sample_size: int
    num_data: int
    solve_fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    residual_fn: Callable[[np.ndarray, np.ndarray | None], np.ndarray]

    def solve(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.solve_fn(samples)

    def residuals_sq(self, models: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        return self.residual_fn(models, idx)
