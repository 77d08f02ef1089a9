"""Success rates over training seeds and episodes: a two-level bootstrap (lerobot_kepler.bootstrap's level,
replicate count, streams and percentile summary).

A row trained with S seeds and scored on the same E evaluation episodes is a [S, E] table of successes.
Its success rate varies with the training seed (another seed, another policy) and with the episodes, so
each replicate resamples both: S seeds with replacement, then, within each drawn seed, E of its episodes
with replacement (Davison & Hinkley 1997, section 3.8, nested resampling: the outer level first). One seed
(S = 1) reduces to resampling episodes, where the study reports the Wilson interval instead (it does
not collapse to a point at 0 or E successes).

A difference a - b between two rows is paired on the evaluation seeds: the k-th drawn seed of a and the
k-th drawn seed of b use the same drawn episodes (env seeds), while each row draws its own training seeds
(their training runs are independent). A row with fewer seeds uses the first of the shared episode draws.
"""

from __future__ import annotations

import numpy as np

from lerobot_kepler.bootstrap import CI_LEVEL, N_BOOT, paired_test, stream_rng, summarise


def _table(successes) -> np.ndarray:
    x = np.asarray(successes, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"successes must be [seeds, episodes] with at least one of each, got shape {x.shape}")
    return x


def _means(x: np.ndarray, seeds: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """[B] replicate means of x [S, E] at drawn seeds [B, S] and per-seed drawn episodes [B, S, E]."""
    return x[seeds[:, :, None], episodes].mean(axis=(1, 2))


def replicates(successes, n_boot: int = N_BOOT, seed: int = 0, *, stream: str) -> np.ndarray:
    """Replicates [B] of the success rate of a [S, E] table: seeds resampled, then episodes within each."""
    x = _table(successes)
    n_seeds, n_episodes = x.shape
    rng = stream_rng(seed, stream)
    seeds = rng.integers(0, n_seeds, (n_boot, n_seeds))
    episodes = rng.integers(0, n_episodes, (n_boot, n_seeds, n_episodes))
    return _means(x, seeds, episodes)


def interval(successes, n_boot: int = N_BOOT, seed: int = 0, level: float = CI_LEVEL, *, stream: str) -> dict:
    """{"value", "se", "ci_low", "ci_high", "n_seeds", "n_episodes"} of a [S, E] table."""
    x = _table(successes)
    point = float(x.mean())
    return {"value": point, **summarise(point, replicates(x, n_boot, seed, stream=stream), level),
            "n_seeds": x.shape[0], "n_episodes": x.shape[1]}


def paired_difference(a, b, n_boot: int = N_BOOT, seed: int = 0, level: float = CI_LEVEL, *, stream: str) -> dict:
    """a minus b for [Sa, E] and [Sb, E] tables on the same E evaluation seeds (columns in the same order):
    {"difference", "se", "ci_low", "ci_high", "p", "n_seeds_a", "n_seeds_b", "n_shared_seeds"}; p is the
    bootstrap's two-sided p (bootstrap.paired_test)."""
    x, y = _table(a), _table(b)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"paired difference: {x.shape[1]} and {y.shape[1]} evaluation episodes; they must be the same seeds")
    n_episodes, most = x.shape[1], max(x.shape[0], y.shape[0])
    rng = stream_rng(seed, stream)
    episodes = rng.integers(0, n_episodes, (n_boot, most, n_episodes))  # shared by the two rows
    seeds_a = rng.integers(0, x.shape[0], (n_boot, x.shape[0]))
    seeds_b = rng.integers(0, y.shape[0], (n_boot, y.shape[0]))
    reps = _means(x, seeds_a, episodes[:, : x.shape[0]]) - _means(y, seeds_b, episodes[:, : y.shape[0]])
    test = paired_test(float(x.mean() - y.mean()), reps, level)
    return {"difference": test["diff"], "se": test["se"], "ci_low": test["ci_low"], "ci_high": test["ci_high"],
            "p": test["p"], "n_seeds_a": x.shape[0], "n_seeds_b": y.shape[0], "n_shared_seeds": n_episodes}
