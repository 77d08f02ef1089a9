"""The scikit-learn probes and metrics equal the closed forms they replaced (to 1e-6).

Each reference below is the hand-written implementation this package used before it moved to
scikit-learn, kept here as the statement of what the library call computes."""

import numpy as np
import pytest
from scipy.stats import rankdata

from lerobot_kepler import metrics
from lerobot_kepler.evaluation.api import pca_feature
from lerobot_kepler.evaluation.probes import logistic_probe
from lerobot_kepler.metrics import ridge_probe


def _standardise(x_fit, x):
    std = x_fit.std(0)
    return (x - x_fit.mean(0)) / np.where(std > 1e-12, std, 1.0)


def _ridge_closed_form(x, y, x_new, alpha=10.0):
    """Standardised features, centred targets, (X'X + a I) W = X'Y in the primal or the dual."""
    xs, yc = _standardise(x, x), y - y.mean(0)
    n, d = xs.shape
    if n >= d:
        coef = np.linalg.solve(xs.T @ xs + alpha * np.eye(d), xs.T @ yc)
    else:
        coef = xs.T @ np.linalg.solve(xs @ xs.T + alpha * np.eye(n), yc)
    return _standardise(x, x_new) @ coef + y.mean(0)


@pytest.mark.parametrize("n,d", [(300, 20), (40, 100)])  # primal and dual regimes
def test_ridge_pipeline_equals_the_closed_form(n, d):
    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, d)) * rng.uniform(0.1, 10, d) + rng.normal(size=d)
    x[:, 3] = 2.0  # a constant feature: standardised to 0 by both
    y = x[:, :5] @ rng.normal(size=(5, 4)) + rng.normal(size=(n, 4))
    x_new = rng.normal(size=(50, d))
    np.testing.assert_allclose(ridge_probe().fit(x, y).predict(x_new), _ridge_closed_form(x, y, x_new), atol=1e-6)


def test_r2_auroc_standardise_equal_their_definitions():
    rng = np.random.default_rng(1)
    y = rng.normal(size=(200, 3)) * [1, 5, 0]  # the third column is constant: skipped
    pred = y + rng.normal(size=y.shape)
    sse, sst = ((y - pred) ** 2).sum(0), ((y - y.mean(0)) ** 2).sum(0)
    assert metrics.r2_score(y, pred) == pytest.approx(np.mean(1 - sse[:2] / sst[:2]), abs=1e-12)
    labels = rng.random(300) > 0.5
    scores = rng.normal(size=300) + labels
    scores[:20] = 0.3  # ties
    ranks = rankdata(scores)
    n_pos, n_neg = labels.sum(), (~labels).sum()
    mann_whitney = (ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg)
    assert metrics.auroc(labels, scores) == pytest.approx(mann_whitney, abs=1e-12)
    np.testing.assert_allclose(metrics.standardise(y), _standardise(y, y), atol=1e-12)


def test_logistic_pipeline_minimises_the_penalised_mean_log_loss():
    """The old probe minimised mean BCE + 10 ||w||^2 / 2N by LBFGS; the sklearn pipeline's optimum
    has zero gradient of exactly that objective (checked to 1e-6)."""
    rng = np.random.default_rng(2)
    x = rng.normal(size=(400, 6)) * 3 + 1
    labels = (x[:, 0] + 0.5 * rng.normal(size=400)) > 1
    probe = logistic_probe().fit(x, labels)
    xs = _standardise(x, x)
    logits = probe.decision_function(x)
    lr = probe[-1]
    np.testing.assert_allclose(xs @ lr.coef_[0] + lr.intercept_[0], logits, atol=1e-9)
    residual = 1 / (1 + np.exp(-logits)) - labels
    grad_w = xs.T @ residual / len(x) + 10.0 * lr.coef_[0] / len(x)
    assert np.abs(grad_w).max() < 1e-6 and abs(residual.mean()) < 1e-6


def test_pca_feature_equals_the_svd_of_the_centred_train_rows_up_to_sign():
    rng = np.random.default_rng(3)
    data = rng.normal(size=(100, 30)) @ rng.normal(size=(30, 30))
    train = np.r_[np.ones(80, bool), np.zeros(20, bool)]
    (projected,), note = pca_feature([data], [train], 8)
    mean = data[train].mean(0)
    _, _, vt = np.linalg.svd(data[train] - mean, full_matrices=False)
    reference = (data - mean) @ vt[:8].T
    signs = np.sign((projected * reference).sum(0))
    np.testing.assert_allclose(projected * signs, reference, atol=1e-6 * np.abs(reference).max())
    assert note is None
