"""The scikit-learn probes and metrics equal the closed forms they replaced, up to float64 rounding.

Each reference below is the hand-written implementation this package used before it moved to
scikit-learn, kept here as the statement of what the library call computes."""

import numpy as np
import pytest
from scipy.stats import rankdata

from lerobot_kepler import metrics
from lerobot_kepler.evaluation.extractors.pca import pca_feature
from lerobot_kepler.evaluation.probes import logistic_probe
from lerobot_kepler.metrics import ridge_probe

from .. import tolerances as tol


def _standardise(x_fit, x):
    std = x_fit.std(0)
    return (x - x_fit.mean(0)) / np.where(std > 1e-12, std, 1.0)


def _ridge_closed_form(x, y, x_new, alpha=10.0):
    """Standardised features, centred targets, (X'X + a I) W = X'Y in the primal or the dual.

    Returns the predictions and the bound on how far another backward-stable solver's may lie: forming the
    system sums n products (gamma_n), LU or Cholesky of its m x m matrix adds gamma_(3m) of backward error
    (Higham Thms 9.4, 10.3), which the matrix's condition number carries to the coefficients (Thm 7.2);
    each prediction is a dot product of d of them with its standardised features."""
    xs, yc = _standardise(x, x), y - y.mean(0)
    n, d = xs.shape
    system = xs.T @ xs + alpha * np.eye(d) if n >= d else xs @ xs.T + alpha * np.eye(n)
    if n >= d:
        coef = np.linalg.solve(system, xs.T @ yc)
    else:
        coef = xs.T @ np.linalg.solve(system, yc)
    xs_new = _standardise(x, x_new)
    magnitude = np.linalg.cond(system) * np.linalg.norm(xs_new, axis=1, keepdims=True) * np.linalg.norm(coef, axis=0)
    return xs_new @ coef + y.mean(0), tol.reordered(n + 3 * len(system) + d, magnitude, np.float64)


@pytest.mark.parametrize("n,d", [(300, 20), (40, 100)])  # primal and dual regimes
def test_ridge_pipeline_equals_the_closed_form(n, d):
    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, d)) * rng.uniform(0.1, 10, d) + rng.normal(size=d)
    x[:, 3] = 2.0  # a constant feature: standardised to 0 by both
    y = x[:, :5] @ rng.normal(size=(5, 4)) + rng.normal(size=(n, 4))
    x_new = rng.normal(size=(50, d))
    expected, bound = _ridge_closed_form(x, y, x_new)
    assert (np.abs(ridge_probe().fit(x, y).predict(x_new) - expected) <= bound).all()


def test_r2_auroc_standardise_equal_their_definitions():
    rng = np.random.default_rng(1)
    y = rng.normal(size=(200, 3)) * [1, 5, 0]  # the third column is constant: skipped
    pred = y + rng.normal(size=y.shape)
    sse, sst = ((y - pred) ** 2).sum(0), ((y - y.mean(0)) ** 2).sum(0)
    # sse and sst: sums of n squares (sst's of deviations from a mean of n): each ratio within gamma_(2n + 1)
    ratio = sse[:2] / sst[:2]
    assert metrics.r2_score(y, pred) == pytest.approx(np.mean(1 - ratio), abs=tol.reordered(2 * len(y) + 1, ratio.max(), np.float64))
    labels = rng.random(300) > 0.5
    scores = rng.normal(size=300) + labels
    scores[:20] = 0.3  # ties
    ranks = rankdata(scores)
    n_pos, n_neg = labels.sum(), (~labels).sum()
    mann_whitney = (ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg)
    # rank sums are exact in float64; the ROC curve's trapezoids sum at most 2 per sample of positive terms <= 1
    assert metrics.auroc(labels, scores) == pytest.approx(mann_whitney, abs=tol.reordered(2 * len(scores), 1.0, np.float64))
    # a mean and a variance of n values each (the two implementations sum them differently), then (y - mean) / std
    std = y.std(0)[:2]
    bound = tol.reordered(3 * len(y), (np.abs(y) + np.abs(y.mean(0))).max() / std.min(), np.float64)
    np.testing.assert_allclose(metrics.standardise(y), _standardise(y, y), rtol=0, atol=bound)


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
    # the scaler's mean and std of n rows (other sums than _standardise's), then a dot product of d terms
    magnitude = np.abs(xs) @ np.abs(lr.coef_[0]) + abs(lr.intercept_[0])
    np.testing.assert_allclose(xs @ lr.coef_[0] + lr.intercept_[0], logits, rtol=0,
                               atol=tol.reordered(3 * len(x) + x.shape[1], magnitude.max(), np.float64))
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
    # pca_feature returns float32 (one rounding); the two float64 SVDs are backward stable, so their directions
    # differ by at most gamma ||A|| / gap (Davis-Kahan), the gap to the neighbouring singular values
    s = np.linalg.svd(data[train] - mean, compute_uv=False)
    gap = np.minimum(s[:8] - s[1:9], np.r_[np.inf, s[:7] - s[1:8]])
    rows = np.linalg.norm(data - mean, axis=1, keepdims=True)
    bound = tol.rounded(np.abs(reference), np.float32) + tol.reordered(data[train].size, rows * s[0] / gap, np.float64)
    assert (np.abs(projected * signs - reference) <= bound).all()
    assert note is None
