"""Success-rate statistics of the closed-loop study (`bootstrap.wilson`, `paired_successes`): known
Wilson bounds, McNemar's exact p on discordant seeds, and the paired bootstrap being the plain
resampling of seeds it says it is."""

import numpy as np
import pytest

from lerobot_kepler import bootstrap
from lerobot_kepler.bootstrap import paired_successes, wilson

from .. import tolerances as tol


def test_wilson_and_paired_statistics():
    low, high = wilson(0, 50)
    assert low == 0 and abs(high - 0.0713) < 1e-3  # Wilson's upper bound for 0/50
    low, high = wilson(25, 50)
    assert abs(low - 0.3664) < 1e-3 and abs(high - 0.6336) < 1e-3
    a = {s: True for s in range(10)}
    b = {s: False for s in range(10)}
    result = paired_successes(a, b)
    assert result["difference"] == 1 and result["only_a"] == 10 and abs(result["mcnemar_p"] - 2 * 0.5**10) < 1e-12
    with pytest.raises(ValueError, match="share no evaluation seeds"):
        paired_successes(a, {100: True})


def test_the_paired_interval_resamples_seeds_with_their_two_outcomes_together():
    """The interval is the percentile interval of the mean difference over N_BOOT draws of seed indices
    (numpy's generator, seed 0), the two policies' outcomes of a drawn seed kept together."""
    rng = np.random.default_rng(7)
    x, y = rng.random(40) < 0.6, rng.random(40) < 0.4
    result = paired_successes(dict(enumerate(x)), dict(enumerate(y)))
    diff = x.astype(float) - y.astype(float)
    draws = np.random.default_rng(0).integers(0, len(diff), (bootstrap.N_BOOT, len(diff)))
    tail = (1 - bootstrap.CI_LEVEL) / 2
    low, high = np.quantile(diff[draws].mean(1), [tail, 1 - tail])
    # the same draws: each mean sums 40 terms of |x| <= 1 in an order of its library's own, then the
    # percentile interpolates two of them (3 more roundings of values <= 1)
    bound = tol.reordered(len(diff), 1.0, np.float64) + tol.rounded(1.0, np.float64, roundings=3)
    assert result["ci_low"] == pytest.approx(low, abs=bound) and result["ci_high"] == pytest.approx(high, abs=bound)
    assert result["ci_low"] < result["difference"] < result["ci_high"]


def test_one_shared_seed_gives_its_own_difference_as_the_interval():
    result = paired_successes({3: True, 4: True}, {3: False})
    assert result["n_shared_seeds"] == 1 and result["ci_low"] == result["ci_high"] == result["difference"] == 1.0
    assert result["mcnemar_p"] == 1.0  # one discordant seed: a two-sided binomial test cannot reject
