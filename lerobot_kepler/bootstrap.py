"""Cluster bootstrap over held-out groups (method notes, "Cluster bootstrap for an R^2 difference").

Probes are fit once on train groups; each of B replicates resamples the held-out *groups* (scenes
or (cfg, task, user) groups) with replacement and recomputes the statistic on the resampled rows.
Rows of one group are never split, because frames of one scene are not independent.

Replicate draws depend only on (groups, n_boot, seed, stream), so two features scored on the same rows
of one stream (one robot) with the same seed see the same resamples: their replicate differences form
the paired test. Different streams (robots) draw independent resamples even when their group counts
are equal, so the replicate means over robots are a stratified bootstrap of the robot mean.
R^2 replicates are computed from per-group sufficient statistics, so 2000 replicates cost one
[B, G] x [G, T] product instead of 2000 refits of the score.

Closed-loop success rates (lerobot_kepler.closed_loop) use the same level and replicate count: a Wilson
interval per policy, and per pair of policies over the evaluation seeds both ran, a paired bootstrap of
the success-rate difference (each seed its own cluster) and McNemar's exact test.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np
from scipy import stats

N_BOOT = 2000
CI_LEVEL = 0.95


def stream_rng(seed: int, stream: str) -> np.random.Generator:
    """The generator of one resampling stream: SeedSequence([seed, crc32(stream)]). crc32, not hash():
    Python salts str hashes per process, and the resamples must be the same in every run."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(stream.encode("utf-8"))]))


def replicate_counts(groups, n_boot: int = N_BOOT, seed: int = 0, *, stream: str) -> tuple[np.ndarray, np.ndarray]:
    """[N] group labels -> (counts [B, G] of each group in each replicate, row -> group index [N]).
    `stream` names the independent resampling stream (the robot): same stream, same resamples."""
    _, inverse = np.unique(np.asarray(groups), return_inverse=True)
    n_groups = int(inverse.max()) + 1 if len(inverse) else 0
    if n_groups < 2:
        raise ValueError(f"cluster bootstrap needs at least two held-out groups, got {n_groups}")
    rng = stream_rng(seed, stream)
    counts = rng.multinomial(n_groups, np.full(n_groups, 1.0 / n_groups), size=n_boot).astype(np.float64)
    return counts, inverse.reshape(-1)


def _group_sums(values: np.ndarray, inverse: np.ndarray, n_groups: int) -> np.ndarray:
    out = np.zeros((n_groups,) + values.shape[1:])
    np.add.at(out, inverse, values)
    return out


def r2_replicates(y_true, y_pred, groups, n_boot: int = N_BOOT, seed: int = 0, *, stream: str) -> np.ndarray:
    """Bootstrap replicates [B] of the column-averaged R^2 (metrics.r2_score) of [N, T] predictions."""
    y_true = np.asarray(y_true, dtype=np.float64).reshape(len(y_true), -1)
    y_pred = np.asarray(y_pred, dtype=np.float64).reshape(len(y_pred), -1)
    counts, inverse = replicate_counts(groups, n_boot, seed, stream=stream)
    n_groups = counts.shape[1]
    shift = y_true.mean(0)  # R^2 is shift-invariant; centring keeps sum(y^2) - sum(y)^2/n accurate
    yc = y_true - shift
    n = counts @ _group_sums(np.ones((len(yc), 1)), inverse, n_groups)  # [B, 1]
    sum_y = counts @ _group_sums(yc, inverse, n_groups)
    sum_yy = counts @ _group_sums(yc**2, inverse, n_groups)
    sse = counts @ _group_sums((y_true - y_pred) ** 2, inverse, n_groups)
    sst = sum_yy - sum_y**2 / n
    varies = sst > 1e-12 * n
    r2 = np.where(varies, 1.0 - sse / np.where(varies, sst, 1.0), np.nan)
    with np.errstate(invalid="ignore"):
        return np.nanmean(np.where(varies.any(1, keepdims=True), r2, 0.0), axis=1)


def statistic_replicates(groups, statistic: Callable[[np.ndarray], float], n_boot: int = N_BOOT,
                         seed: int = 0, *, stream: str) -> np.ndarray:
    """Replicates [B] of any statistic(row_indices) -> float under the group resampling (slower path,
    for statistics without sufficient group sums, e.g. distance correlation)."""
    counts, inverse = replicate_counts(groups, n_boot, seed, stream=stream)
    rows_of_group = [np.flatnonzero(inverse == g) for g in range(counts.shape[1])]
    out = np.empty(len(counts))
    for b, row_counts in enumerate(counts.astype(int)):
        idx = np.concatenate([np.tile(rows_of_group[g], c) for g, c in enumerate(row_counts) if c])
        out[b] = statistic(idx)
    return out


def summarise(point: float, replicates: np.ndarray, level: float = CI_LEVEL) -> dict:
    """{"se", "ci_low", "ci_high"}: replicate std and percentile interval."""
    reps = np.asarray(replicates, dtype=np.float64)
    reps = reps[np.isfinite(reps)]
    if len(reps) == 0:
        return {"se": float("nan"), "ci_low": float("nan"), "ci_high": float("nan")}
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(reps, [tail, 1.0 - tail])
    return {"se": float(reps.std(ddof=1)), "ci_low": float(low), "ci_high": float(high)}


def paired_test(diff_point: float, diff_replicates: np.ndarray, level: float = CI_LEVEL) -> dict:
    """Paired bootstrap test of a difference a - b from its replicates (same resamples for a and b):
    {"diff", "se", "ci_low", "ci_high", "p"} with two-sided p = 2 min(P(d <= 0), P(d >= 0))."""
    reps = np.asarray(diff_replicates, dtype=np.float64)
    reps = reps[np.isfinite(reps)]
    if len(reps) == 0:
        return {"diff": float(diff_point), **summarise(diff_point, reps, level), "p": float("nan")}
    p = min(1.0, 2.0 * min((reps <= 0).mean(), (reps >= 0).mean()))
    return {"diff": float(diff_point), **summarise(diff_point, reps, level), "p": float(p)}


def wilson(successes: int, n: int, level: float = CI_LEVEL) -> tuple[float, float]:
    """Wilson score interval of a success rate k / n (nan, nan without episodes)."""
    if n == 0:
        return float("nan"), float("nan")
    ci = stats.binomtest(successes, n).proportion_ci(confidence_level=level, method="wilson")
    return float(ci.low), float(ci.high)


def mcnemar_p(only_a: int, only_b: int) -> float:
    """McNemar's exact two-sided p-value: a binomial test of the discordant pairs (1 when there are none)."""
    return float(stats.binomtest(only_a, only_a + only_b, 0.5).pvalue) if only_a + only_b else 1.0


def paired_successes(a: dict[int, bool], b: dict[int, bool], n_boot: int = N_BOOT, seed: int = 0, level: float = CI_LEVEL) -> dict:
    """a minus b over the seeds both ran ({seed: success} each): the success-rate difference, its paired
    percentile bootstrap interval (seeds resampled, the two outcomes of a seed together), and McNemar's p."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        raise ValueError("paired comparison: the two policies share no evaluation seeds")
    x = np.array([a[s] for s in seeds], dtype=float)
    y = np.array([b[s] for s in seeds], dtype=float)
    diff = x - y
    if len(seeds) == 1:  # scipy needs two observations; every resample of one seed is that seed
        low = high = float(diff[0])
    else:
        ci = stats.bootstrap((x, y), lambda u, v, axis: np.mean(u - v, axis=axis), paired=True, vectorized=True,
                             n_resamples=n_boot, confidence_level=level, method="percentile",
                             rng=np.random.default_rng(seed)).confidence_interval
        low, high = float(ci.low), float(ci.high)
    only_a, only_b = int(((x == 1) & (y == 0)).sum()), int(((x == 0) & (y == 1)).sum())
    return {"n_shared_seeds": len(seeds), "difference": float(diff.mean()), "ci_low": low, "ci_high": high,
            "only_a": only_a, "only_b": only_b, "mcnemar_p": mcnemar_p(only_a, only_b)}
