"""Success-rate statistics: Wilson 95% intervals and paired comparisons of policies over shared seeds."""

from __future__ import annotations

import numpy as np
from scipy.stats import binomtest

CONFIDENCE = 0.95
BOOTSTRAP = 2000


def wilson(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a success rate (scipy's binomtest(...).proportion_ci(method="wilson"))."""
    if n == 0:
        return float("nan"), float("nan")
    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def paired(a: dict[int, bool], b: dict[int, bool], seed: int = 0) -> dict:
    """a minus b over the seeds both ran: success-rate difference, a bootstrap 95% interval over seeds
    (pairs resampled together), and McNemar's exact p-value (binomial test on the discordant seeds)."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        raise ValueError("paired comparison: the two policies share no evaluation seeds")
    x = np.array([a[s] for s in seeds], dtype=float)
    y = np.array([b[s] for s in seeds], dtype=float)
    diff = x - y
    rng = np.random.default_rng(seed)
    boot = diff[rng.integers(0, len(diff), (BOOTSTRAP, len(diff)))].mean(1)
    only_a, only_b = int(((x == 1) & (y == 0)).sum()), int(((x == 0) & (y == 1)).sum())
    p = binomtest(only_a, only_a + only_b, 0.5).pvalue if only_a + only_b else 1.0
    low, high = np.quantile(boot, [(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2])
    return {"n_shared_seeds": len(seeds), "difference": float(diff.mean()), "ci_low": float(low), "ci_high": float(high),
            "only_a": only_a, "only_b": only_b, "mcnemar_p": float(p)}
