"""The two-level bootstrap of success over training seeds and episodes (closed_loop.seed_bootstrap): on
synthetic successes with a known rate it covers the truth at about its nominal level where an interval
that ignores the training seed does not, it widens with the seed-to-seed spread, and a paired difference
keeps the two rows' outcomes on the same episodes together."""

import math

import numpy as np
import pytest
from scipy import stats

from lerobot_kepler.bootstrap import CI_LEVEL, wilson
from lerobot_kepler.closed_loop import seed_bootstrap

from .. import tolerances as tol

SEEDS, EPISODES, TRIALS, N_BOOT = 10, 50, 200, 1000
RATE, SEED_SD = 0.5, 0.15  # true mean success, and its spread over training seeds


def _study(rng) -> np.ndarray:
    """[SEEDS, EPISODES] successes: each training seed its own success rate, Beta around RATE."""
    a = RATE * (RATE * (1 - RATE) / SEED_SD**2 - 1)  # Beta(a, a): mean 0.5, sd SEED_SD
    rates = rng.beta(a, a, SEEDS)
    return rng.random((SEEDS, EPISODES)) < rates[:, None]


def _normal_coverage(width_ratio: float) -> float:
    """Coverage of a nominal interval whose half-width is width_ratio times the right one (normal approximation)."""
    z = stats.norm.ppf(0.5 + CI_LEVEL / 2)
    return 2 * stats.norm.cdf(z * width_ratio) - 1


def test_the_interval_covers_the_true_rate_where_a_pooled_one_does_not():
    rng = np.random.default_rng(3)
    two_level = pooled = 0
    for trial in range(TRIALS):
        table = _study(rng)
        ci = seed_bootstrap.interval(table, n_boot=N_BOOT, seed=trial, stream="coverage")
        two_level += ci["ci_low"] <= RATE <= ci["ci_high"]
        low, high = wilson(int(table.sum()), table.size)  # every episode as if independent
        pooled += low <= RATE <= high
    two_level, pooled = two_level / TRIALS, pooled / TRIALS
    slack = tol.sampling(math.sqrt(CI_LEVEL * (1 - CI_LEVEL)), TRIALS)
    # A percentile bootstrap over S seeds sees the seed variance times (S - 1) / S: its expected coverage.
    assert two_level >= _normal_coverage(math.sqrt((SEEDS - 1) / SEEDS)) - slack
    # Wilson on the pooled episodes has the binomial width only; the true sd adds the seed spread.
    true_sd = math.sqrt(SEED_SD**2 / SEEDS + (RATE * (1 - RATE) - SEED_SD**2) / (SEEDS * EPISODES))
    pooled_sd = math.sqrt(RATE * (1 - RATE) / (SEEDS * EPISODES))
    assert pooled <= _normal_coverage(pooled_sd / true_sd) + slack
    assert two_level > pooled


def test_the_interval_widens_with_the_spread_over_seeds():
    """Three seeds at 10, 25 and 40 of 50 against three at 25 of 50: the same rate, one interval much wider."""
    spread = np.zeros((3, EPISODES), dtype=bool)
    for s, k in enumerate((10, 25, 40)):
        spread[s, :k] = True
    even = np.zeros((3, EPISODES), dtype=bool)
    even[:, :25] = True
    wide, narrow = (seed_bootstrap.interval(t, stream="width") for t in (spread, even))
    assert wide["value"] == narrow["value"] == 0.5
    assert wide["ci_high"] - wide["ci_low"] > 2 * (narrow["ci_high"] - narrow["ci_low"])
    assert wide["n_seeds"] == 3 and wide["n_episodes"] == EPISODES


def test_a_paired_difference_keeps_the_episodes_together():
    rng = np.random.default_rng(5)
    b = np.tile(rng.random(EPISODES) < 0.5, (3, 1))  # three seeds, the same outcomes: no seed spread
    same = seed_bootstrap.paired_difference(b, b, stream="paired")
    assert same["difference"] == same["ci_low"] == same["ci_high"] == 0 and same["p"] == 1
    a, b = b[:1].copy(), b[:1]  # one training seed each
    a[:, np.flatnonzero(~b[0])[:5]] = True  # a succeeds wherever b does, and on 5 episodes more
    better = seed_bootstrap.paired_difference(a, b, stream="paired")
    assert better["difference"] == pytest.approx(5 / EPISODES) and better["ci_low"] > 0 and better["p"] < 1 - CI_LEVEL
    # Unpaired, the two rates' own intervals overlap: the pairing is what resolves the difference.
    ia, ib = (seed_bootstrap.interval(t, stream="paired") for t in (a, b))
    assert ia["ci_low"] < ib["ci_high"]


def test_the_tables_must_share_their_evaluation_episodes():
    with pytest.raises(ValueError, match="same seeds"):
        seed_bootstrap.paired_difference(np.ones((2, 5)), np.ones((2, 6)), stream="x")
    with pytest.raises(ValueError, match=r"\[seeds, episodes\]"):
        seed_bootstrap.interval(np.ones(5), stream="x")
