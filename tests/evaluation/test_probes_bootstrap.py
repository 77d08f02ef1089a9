"""Probes recover what they should; the cluster bootstrap covers a known difference."""

import numpy as np
import pytest

from lerobot_kepler import metrics
from lerobot_kepler import bootstrap
from lerobot_kepler.evaluation.probes import MLPProbe, logistic_probe
from lerobot_kepler.metrics import ridge_probe


def test_ridge_recovers_a_linear_map():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 10)) * rng.uniform(0.1, 10, 10) + 5
    y = x @ rng.normal(size=(10, 3)) + 1.0
    assert metrics.r2_score(y, ridge_probe().fit(x, y).predict(x)) > 0.999


def test_mlp_probe_beats_ridge_on_a_nonlinear_target():
    rng = np.random.default_rng(0)
    x = rng.uniform(-3, 3, size=(700, 2))
    y = np.sin(2 * x[:, :1]) * np.cos(x[:, 1:])
    train, test = slice(0, 500), slice(500, None)
    ridge = metrics.r2_score(y[test], ridge_probe().fit(x[train], y[train]).predict(x[test]).reshape(-1, 1))
    mlp = metrics.r2_score(y[test], MLPProbe(hidden=64, epochs=60, batch_size=64, lr=3e-3).fit(x[train], y[train]).predict(x[test]))
    assert mlp > 0.8 > ridge + 0.5


def test_logistic_probe_separates_separable_classes():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 5))
    labels = x[:, 0] + 0.5 * x[:, 1] > 0
    probe = logistic_probe().fit(x, labels)
    assert (probe.predict(x) == labels).mean() > 0.95
    assert metrics.auroc(labels, probe.decision_function(x)) > 0.99


def _grouped_sample(rng, n_groups, per_group):
    """Targets with a group random effect; predictor a is better than b by construction."""
    groups = np.repeat(np.arange(n_groups), per_group)
    signal = rng.normal(size=n_groups)[groups] + rng.normal(size=len(groups))
    y = signal[:, None]
    pred_a = (signal + rng.normal(scale=0.6, size=len(groups)))[:, None]
    pred_b = (signal + rng.normal(scale=0.9, size=len(groups)))[:, None]
    return y, pred_a, pred_b, groups


def test_r2_replicates_equal_direct_recomputation():
    rng = np.random.default_rng(1)
    y, pred_a, _, groups = _grouped_sample(rng, 12, 7)
    reps = bootstrap.r2_replicates(y, pred_a, groups, n_boot=5, seed=3, stream="ur5")
    counts, inverse = bootstrap.replicate_counts(groups, 5, 3, stream="ur5")
    for b in range(5):
        idx = np.concatenate([np.flatnonzero(inverse == g).repeat(1) for g in range(12) for _ in range(int(counts[b, g]))])
        assert reps[b] == pytest.approx(metrics.r2_score(y[idx], pred_a[idx]))


def test_paired_bootstrap_interval_covers_the_true_difference():
    """Population difference of R^2 (1 - 0.36/2 vs 1 - 0.81/2 = 0.225); 95% intervals from 60
    simulated held-out sets of 40 groups must cover it about 95% of the time."""
    rng = np.random.default_rng(0)
    truth = (1 - 0.36 / 2) - (1 - 0.81 / 2)
    covered, significant = 0, 0
    for _ in range(60):
        y, pa, pb, groups = _grouped_sample(rng, 40, 10)
        diff = metrics.r2_score(y, pa) - metrics.r2_score(y, pb)
        reps = (bootstrap.r2_replicates(y, pa, groups, 500, stream="ur5")
                - bootstrap.r2_replicates(y, pb, groups, 500, stream="ur5"))
        test = bootstrap.paired_test(diff, reps)
        covered += test["ci_low"] <= truth <= test["ci_high"]
        significant += test["p"] < 0.05
    assert covered >= 52  # 0.95 * 60 = 57; allow Monte Carlo slack
    assert significant == 60


def test_bootstrap_needs_two_groups():
    with pytest.raises(ValueError, match="two held-out groups"):
        bootstrap.replicate_counts(np.zeros(10), stream="ur5")
