"""The objective: batched hide-variants equal the plain reference; masking rules of the ee terms."""

from __future__ import annotations

import pytest
import torch

from lerobot_kepler.configuration_kepler import KeplerConfig
from lerobot_kepler.fuser import KeplerFuser
from lerobot_kepler.training.objective import KeplerObjective, ObjectiveConfig
from lerobot_kepler.training.reference import ReferenceObjective


def _batch(b=48, seed=0, ee_rows=None):
    g = torch.Generator().manual_seed(seed)
    batch = dict(vision_tokens=torch.randn(b, 196, 32, generator=g), motor=torch.randn(b, 1, 8, 3, generator=g),
                 motor_mask=torch.rand(b, 8, 3, generator=g) > 0.2, ee=torch.randn(b, 13, 15, generator=g),
                 ee_mask=torch.rand(b, 13, generator=g) > 0.4)
    if ee_rows is not None:
        batch["ee_mask"][ee_rows:] = False  # robots without a force sensor
    return batch


def _objective(target="encoder", **kw):
    torch.manual_seed(0)
    objective = KeplerObjective(KeplerFuser(KeplerConfig(vision_dim=32, dim=32, heads=4)), ObjectiveConfig(target=target, num_slices=64, **kw))
    with torch.no_grad():  # an EMA target that has drifted from the online weights
        for p in objective.target_fuser.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return objective


@pytest.mark.parametrize("target", ["encoder", "projection"])
def test_batched_objective_equals_the_plain_reference_in_value_and_gradient(target):
    fast = _objective(target)
    ref = ReferenceObjective(fast)
    batch = _batch(ee_rows=30)
    a, b = fast(batch, step=3), ref(batch, step=3)
    for k in a:
        assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-5), k
    a["loss"].backward()
    b["loss"].backward()
    assert torch.allclose(fast.fuser.proj_v.weight.grad, ref.fuser.proj_v.weight.grad, rtol=1e-3, atol=1e-6)
    assert torch.allclose(fast.heads["m"][1].weight.grad, ref.heads["m"][1].weight.grad, rtol=1e-3, atol=1e-6)


def test_ee_terms_ignore_samples_without_a_force_sensor():
    objective = _objective(min_sigreg_samples=16)
    batch = _batch(ee_rows=20)
    base = objective(batch, step=0)
    changed = {**batch, "ee": batch["ee"].clone()}
    changed["ee"][20:] = 100.0  # values behind an all-False ee mask
    after = objective(changed, step=0)
    for k in ("pred_e", "sigreg_e"):
        assert torch.allclose(base[k], after[k])
    assert base["sigreg_e"] > 0
    few = objective(_batch(ee_rows=8), step=0)  # fewer sensored samples than min_sigreg_samples
    assert few["sigreg_e"] == 0 and few["pred_e"] > 0
    none = objective(_batch(ee_rows=0), step=0)
    assert none["pred_e"] == 0 and none["sigreg_e"] == 0 and torch.isfinite(none["loss"])


def test_target_is_stop_gradient():
    objective = _objective()
    objective(_batch(), step=0)["loss"].backward()
    assert all(p.grad is None for p in objective.target_fuser.parameters())
    assert objective.fuser.proj_v.weight.grad.abs().sum() > 0
