"""Closed-form checks of the representation metrics."""

import numpy as np
import pytest
from scipy import special

from lerobot_kepler import metrics

from .. import tolerances as tol


def test_rankme_isotropic_sample_is_near_its_width():
    z = np.random.default_rng(0).normal(size=(20_000, 32))
    assert 0.97 * 32 < metrics.rankme(z) <= 32


def test_rankme_of_rank_one_matrix_is_near_one():
    rng = np.random.default_rng(0)
    z = np.outer(rng.normal(size=1000), rng.normal(size=16))
    # The 15 zero singular values come out within gamma_(N D) ||z|| (a backward-stable SVD, Weyl), so each
    # of their p is at most q = eps + that share, and each adds at most -q log q to the entropy.
    q = metrics.RANKME_EPS + tol.gamma(z.size, np.float64)
    entropy = (z.shape[1] - 1) * -q * np.log(q)
    assert metrics.rankme(z) == pytest.approx(1.0, abs=np.expm1(entropy))


def test_r2_exact_predictor_is_one_mean_predictor_zero_and_constant_columns_skipped():
    y = np.random.default_rng(0).normal(size=(50, 3))
    y[:, 2] = 4.0  # constant: no defined R^2
    assert metrics.r2_score(y, y) == 1.0
    assert metrics.r2_score(y, np.broadcast_to(y.mean(0), y.shape)) == pytest.approx(0.0)
    assert np.isnan(metrics.r2_per_column(y, y)[2])


def test_lda_rank_counts_the_directions_that_separate_classes():
    rng = np.random.default_rng(0)
    classes = np.repeat(np.arange(400), 4)
    means = np.zeros((400, 16))
    means[:, :3] = rng.normal(scale=5, size=(400, 3))  # classes differ along 3 directions only
    z = means[classes] + rng.normal(size=(1600, 16))
    # noise in the class means adds a small tail over the other 13 directions
    assert 3.0 < metrics.lda_effective_rank(z, classes) < 4.5
    means_all = rng.normal(scale=5, size=(400, 16))
    assert metrics.lda_effective_rank(means_all[classes] + rng.normal(size=(1600, 16)), classes) > 13


def test_temporal_classes_group_consecutive_frames_of_one_episode():
    labels = metrics.temporal_classes(["a", "a", "a", "b", "b"], [0, 1, 4, 0, 1], window=2)
    assert labels[0] == labels[1] != labels[2] and labels[3] == labels[4] != labels[0]


def test_distance_correlation_is_one_for_a_monotone_map_and_near_zero_for_noise():
    rng = np.random.default_rng(0)
    y = metrics.standardise(rng.normal(size=(500, 4)))  # d_corr standardises y, so scale z alike
    assert metrics.distance_correlation(3 * y, y, n_pairs=5000) == pytest.approx(1.0)
    assert abs(metrics.distance_correlation(rng.normal(size=(500, 4)), y, n_pairs=5000)) < 0.05


def test_alignment_and_uniformity_closed_forms():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(300, 8))
    assert metrics.alignment(z, 2 * z) == pytest.approx(0.0)
    assert metrics.uniformity(np.ones((50, 8))) == pytest.approx(0.0)  # collapsed: log E exp(0)
    # Uniform on a high-dimensional sphere: ||u - v||^2 = 2 - 2c concentrates at 2, so uniformity -> -4. At
    # d = 512 it is -4 + log E exp(4c), c = u.v, whose moment function on the sphere is E exp(tc) = 0F1(; d/2; t^2/4);
    # the mean of exp(4c) over n_pairs independent pairs has the relative sampling error
    # sqrt(E exp(8c) / E^2 exp(4c) - 1) / sqrt(n_pairs), which the log keeps.
    d, n_pairs = 512, 20_000
    moment = special.hyp0f1(d / 2, 4.0), special.hyp0f1(d / 2, 16.0)  # E exp(4c), E exp(8c)
    sd = np.sqrt(moment[1] / moment[0] ** 2 - 1)
    assert metrics.uniformity(rng.normal(size=(2000, d)), n_pairs=n_pairs) == pytest.approx(-4.0 + np.log(moment[0]),
                                                                                            abs=tol.sampling(sd, n_pairs))


def test_temporal_neighbour_pairs_link_consecutive_frames_only():
    pairs = metrics.temporal_neighbour_pairs(np.array([1, 0, 0, 1]), np.array([0, 1, 0, 1]))
    assert sorted(map(tuple, pairs.tolist())) == [(0, 3), (2, 1)]


def test_auroc_perfect_reversed_and_tied():
    labels = np.array([0, 0, 1, 1])
    assert metrics.auroc(labels, [0.1, 0.2, 0.8, 0.9]) == 1.0
    assert metrics.auroc(labels, [0.9, 0.8, 0.2, 0.1]) == 0.0
    assert metrics.auroc(labels, [0.5] * 4) == 0.5


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="non-finite"):
        metrics.rankme(np.array([[np.nan, 1.0]]))
