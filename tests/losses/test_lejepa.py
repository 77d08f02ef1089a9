"""LeJEPA's multi-view loss: views predict the mean of the global views; lambda mixes in SIGReg."""

from __future__ import annotations

import pytest
import torch

from lerobot_kepler.losses.sigreg import SlicedEppsPulley
from lerobot_kepler.losses.lejepa import lejepa_terms

from .. import tolerances as tol


def _views(v=6, b=128, k=16, seed=0):
    return torch.randn(v, b, k, generator=torch.Generator().manual_seed(seed))


def test_identical_views_have_no_invariance_error():
    z = _views(1).expand(6, -1, -1)
    terms = lejepa_terms(z, num_global=2, sigreg=SlicedEppsPulley(64), step=0)
    assert terms["invariance"].item() == 0.0
    assert terms["sigreg"].item() > 0


def test_the_target_is_the_mean_of_the_global_views_only():
    z = _views()
    sigreg = SlicedEppsPulley(64)
    target = z[:2].mean(0)
    expected = (z - target).square().mean()
    assert torch.equal(lejepa_terms(z, 2, sigreg, step=0)["invariance"], expected)  # the same operations
    moved_local = z.clone()
    moved_local[5] += 10.0  # a local view moves: only its own error grows, the target stays
    moved = lejepa_terms(moved_local, 2, sigreg, step=0)["invariance"]
    # means of V B K non-negative squares against means of B K of them, each within gamma of its size
    rounding = tol.reordered(z.numel(), moved + expected, torch.float32).item()
    torch.testing.assert_close(moved - expected, ((moved_local[5] - target).square().mean() - (z[5] - target).square().mean()) / 6,
                               rtol=0, atol=rounding)


def test_loss_is_the_lambda_mix_and_lambda_zero_ignores_sigreg():
    z = _views()
    sigreg = SlicedEppsPulley(64)
    terms = lejepa_terms(z, 2, sigreg, step=3, lam=0.05)
    assert torch.equal(terms["loss"], 0.95 * terms["invariance"] + 0.05 * terms["sigreg"])  # 1 - 0.05 is the double 0.95
    assert torch.equal(lejepa_terms(z, 2, sigreg, step=3, lam=0.0)["loss"], terms["invariance"])  # 1 * x + 0 * y = x


def test_sigreg_term_separates_spread_from_collapsed_views():
    sigreg = SlicedEppsPulley(128)
    spread = lejepa_terms(_views(), 2, sigreg, step=0)["sigreg"]
    collapsed = lejepa_terms(0.01 * _views(), 2, sigreg, step=0)["sigreg"]
    assert collapsed > 20 * spread


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="V, B, K"):
        lejepa_terms(torch.zeros(8, 16), 2, SlicedEppsPulley(8), step=0)
    with pytest.raises(ValueError, match="num_global"):
        lejepa_terms(_views(2), 3, SlicedEppsPulley(8), step=0)
