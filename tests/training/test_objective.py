"""The objective: batched hide-variants equal the plain reference; masking rules of the ee terms."""

from __future__ import annotations

import inspect

import pytest
import torch

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.fuser import KeplerFuser
from lerobot_kepler.training.objective import KeplerObjective, ObjectiveConfig
from lerobot_kepler.training.reference import ReferenceObjective

from .. import tolerances as tol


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
    objective = KeplerObjective(KeplerFuser(KeplerEncoderConfig(vision_dim=32, dim=32, heads=4)), ObjectiveConfig(target=target, num_slices=64, **kw))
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
    # Two implementations of the same network (online and target fusers, heads): `tolerances.network` bounds
    # their outputs relative to their scale; every term is a mean of non-negative squares of differences of
    # such outputs (SIGReg's of a characteristic function's error), which doubles that relative error.
    keys = batch["vision_tokens"].shape[1] + batch["motor_mask"].shape[1] + batch["ee_mask"].shape[1] + 1  # context, null key
    stages, terms = tol.matrix_products(fast, keys)
    relative = tol.network(2.0, stages, terms)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=relative, atol=0, msg=k)
    a["loss"].backward()
    b["loss"].backward()
    # the gradients: the backward pass through the same stages, then sums over the B x N token rows
    for name in ("fuser.proj_v.weight", "heads.m.1.weight"):
        ours, theirs = fast.get_parameter(name).grad, ref.get_parameter(name).grad
        bound = (relative + tol.reordered(2 * len(batch["vision_tokens"]) * keys, 1.0, torch.float32)) * theirs.norm()
        assert (ours - theirs).norm() <= bound, name


def test_ee_terms_ignore_samples_without_a_force_sensor():
    objective = _objective(min_sigreg_samples=16)
    batch = _batch(ee_rows=20)
    base = objective(batch, step=0)
    changed = {**batch, "ee": batch["ee"].clone()}
    changed["ee"][20:] = 100.0  # values behind an all-False ee mask
    after = objective(changed, step=0)
    for k in ("pred_e", "sigreg_e"):
        assert torch.equal(base[k], after[k]), k  # masked rows enter as zeros: the same computation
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


# ---- named objectives --------------------------------------------------------------------------


def test_paper_objective_is_eq2_exactly_as_before():
    from lerobot_kepler.training.objective import ObjectiveConfig as C

    assert C.named("paper") == C()  # the eq. (2) settings are the dataclass defaults
    with pytest.raises(ValueError, match="unknown objective 'nope'"):
        C.named("nope")
    with pytest.raises(ValueError, match="unknown ObjectiveConfig fields"):
        C.named("paper", wat=1)


def test_online_z_v_equals_the_encoders_exported_latent():
    """export_terms' extra mask variant is z_v: it equals KeplerEncoder.encode(hide=("m", "e"))."""
    from lerobot_kepler.model.modeling_kepler import KeplerEncoder

    torch.manual_seed(0)
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny(backbone_kwargs={"depth": 1}))
    objective = KeplerObjective(encoder.fuser, ObjectiveConfig.named("export_terms", num_slices=16))
    batch = _batch(b=6, ee_rows=3)
    batch["vision_tokens"] = torch.randn(6, 196, encoder.config.vision_dim)
    ctx = encoder.fuser.embed(batch["vision_tokens"], batch["motor"], batch["motor_mask"], batch["ee"], batch["ee_mask"])
    online, _ = objective.online_latents(ctx, step=0)
    exported = encoder.encode(batch, hide=("m", "e"))
    rounding = tol.encoder_outputs(exported.abs().max(), encoder, images=False)  # one batched attention against one
    torch.testing.assert_close(online["z_v"], exported, rtol=0, atol=rounding)
    assert (online["z_v"] - online["z"]).abs().max() > rounding  # the state really is hidden
    terms = objective(batch, step=0)
    assert {"pred_m_zv", "pred_e_zv"} <= set(terms) and terms["pred_m_zv"] > 0


def test_subsets_hide_distinct_nonempty_proper_subsets_per_sample():
    from lerobot_kepler.training.objective import SUBSETS

    objective = _objective(hidden_sets="subsets", subset_draws=3)
    batch = _batch(b=64)
    ctx = objective.fuser.embed(*[batch[k] for k in ("vision_tokens", "motor", "motor_mask", "ee", "ee_mask")])
    _, drawn = objective.online_latents(ctx, step=5)
    hidden = drawn["hidden"]  # [D, B, 3]
    assert hidden.shape == (3, 64, 3) and len(SUBSETS) == 6
    n_hidden = hidden.sum(-1)
    assert ((n_hidden >= 1) & (n_hidden <= 2)).all()  # non-empty, proper
    codes = (hidden.long() * torch.tensor([1, 2, 4])).sum(-1)  # [D, B]
    assert all(len(set(codes[:, b].tolist())) == 3 for b in range(64))  # distinct per sample
    assert len(set(codes.flatten().tolist())) == 6  # every subset drawn somewhere
    v_slice = ctx.slices["v"]
    for d in range(3):  # hidden vision tokens are blocked exactly where v is in the set
        assert (drawn["attend"][d][:, v_slice].any(-1) == ~hidden[d, :, 0]).all()
    terms = objective(batch, step=5)
    assert all(torch.isfinite(terms[k]) and terms[k] > 0 for k in ("pred_v", "pred_m", "pred_e"))


def test_batch_standardised_targets_make_prediction_terms_scale_free():
    """target_norm="batch": a constant offset or a rescaling of the target changes no prediction term."""
    from lerobot_kepler.model.predictors import standardise
    from lerobot_kepler.training.objective import _moments

    t = torch.randn(40, 8)
    present = torch.rand(40) > 0.3
    a = standardise(t, *_moments(t, present)[1:])
    b = standardise(5.0 + 3.0 * t, *_moments(5.0 + 3.0 * t, present)[1:])
    # standardise divides by std + eps: exactly, b = (t - m) / (std + eps / 3), so a and b part by |t - m| (2 eps / 3) / std^2.
    # In float32, _moments' sums of n values and squares give the mean within gamma_n mean|x| and the variance
    # E x^2 - m^2 within gamma_(n + 2) (E x^2 + m^2), which the square root halves relative to the variance;
    # b's inputs 5 + 3t carry a rounding of their own.
    eps = inspect.signature(standardise).parameters["eps"].default
    std, n = t[present].std(0, unbiased=False), int(present.sum())

    def rounding(x):
        m, second = x[present].mean(0), x[present].square().mean(0)
        s = x[present].std(0, unbiased=False)
        error_std = tol.summed(n + 2, second + m.square(), torch.float32) / (2 * s)
        return ((tol.summed(n, x[present].abs().mean(0), torch.float32) + (x - m).abs() * error_std / s) / s
                + tol.rounded(x.abs(), torch.float32) / s)

    bound = (t - t[present].mean(0)).abs() * (2 * eps / 3) / std.square() + rounding(t) + rounding(5.0 + 3.0 * t)
    assert ((a - b).abs() <= bound).all()
    # mean 0 and std std / (std + eps) of the standardised present rows, within their values' rounding and n-term sums
    assert (a[present].mean(0).abs() <= rounding(t).max() + tol.summed(n, a[present].abs().mean(0), torch.float32)).all()
    assert ((a[present].std(0, unbiased=False) - std / (std + eps)).abs() <= rounding(t).max() + tol.summed(2 * n + 2, 1.0, torch.float32)).all()


def test_views_control_never_sees_state_and_crops_follow_the_scales():
    from lerobot_kepler.losses.lejepa import GLOBAL_SCALE, LOCAL_SCALE
    from lerobot_kepler.training.vision_only_views import ViewsObjective, crop_masks

    gen = torch.Generator().manual_seed(0)
    for scales in (GLOBAL_SCALE, LOCAL_SCALE):
        area = crop_masks(196, 500, scales, 2, gen).float().mean(-1)
        assert area.min() >= scales[0] * 0.6 and area.max() <= min(1.0, scales[1] * 1.4)
    torch.manual_seed(0)
    objective = ViewsObjective(KeplerFuser(KeplerEncoderConfig(vision_dim=32, dim=32, heads=4)), ObjectiveConfig(num_slices=16))
    batch = _batch(b=16)
    other = {**batch, "motor": 100 * torch.randn_like(batch["motor"]), "ee": -batch["ee"]}
    a, b = objective(batch, step=1), objective(other, step=1)
    assert torch.equal(a["loss"], b["loss"]) and a["invariance"] > 0
    a["loss"].backward()
    assert objective.fuser.proj_m.weight.grad is None or objective.fuser.proj_m.weight.grad.abs().sum() == 0
    assert objective.fuser.proj_v.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("name", ["paper", "export_terms"])
def test_the_joint_sigreg_ablation_removes_exactly_sigreg_z_from_the_loss(name):
    """joint_sigreg=False: the total drops by sigreg_weight * SIGReg(z), which no longer reaches the
    gradient; every other term is unchanged (same initialisation, batch and step)."""
    def build(**kw):
        torch.manual_seed(0)
        return KeplerObjective(KeplerFuser(KeplerEncoderConfig(vision_dim=32, dim=32, heads=4)),
                               ObjectiveConfig.named(name, num_slices=64, **kw))

    batch = _batch(ee_rows=30)
    full, ablated = build(), build(joint_sigreg=False)
    a, b = full(batch, step=2), ablated(batch, step=2)
    assert set(a) == set(b)
    for k in a:
        if k != "loss":
            assert torch.equal(a[k], b[k]), k  # the same computation on the same weights
    # the totals add the same terms in the same order but one: each sum of the <= 12 weighted terms rounds within
    # gamma_12 of the sum of their magnitudes (all terms are non-negative)
    rounding = tol.summed(len(a), a["loss"] + b["loss"], torch.float32).item()
    torch.testing.assert_close(a["loss"] - b["loss"], full.config.sigreg_weight * a["sigreg_z"], rtol=0, atol=rounding)
    assert not b["sigreg_z"].requires_grad and a["sigreg_z"].requires_grad
    b["loss"].backward()
    assert ablated.fuser.proj_v.weight.grad.abs().sum() > 0


# ---- the scene modality ----------------------------------------------------------------------------------


def _scene_objective(scene_dim=7, **kw):
    torch.manual_seed(0)
    config = KeplerEncoderConfig(vision_dim=32, dim=32, heads=4, scene_dim=scene_dim)
    return KeplerObjective(KeplerFuser(config), ObjectiveConfig(num_slices=64, min_sigreg_samples=8, **kw))


def _scene_batch(b=48, scene_dim=7, with_scene=40, seed=0):
    batch = _batch(b=b, seed=seed)
    g = torch.Generator().manual_seed(seed + 1)
    mask = torch.ones(b, scene_dim, dtype=torch.bool)
    mask[:, -2:] = False  # a padded second object
    mask[with_scene:] = False  # frames without a scene
    return {**batch, "scene": torch.randn(b, scene_dim, generator=g) * mask, "scene_mask": mask}


def test_the_scene_is_one_more_masked_modality_of_the_objective():
    objective = _scene_objective(export_terms=True)
    assert objective.modalities == ("v", "m", "e", "s")
    batch = _scene_batch()
    terms = objective(batch, step=0)
    assert {"pred_s", "sigreg_s", "pred_s_zv"} <= set(terms) and terms["pred_s"] > 0 and terms["sigreg_s"] > 0
    changed = {**batch, "scene": batch["scene"].clone()}
    changed["scene"][40:] = 100.0  # values of frames without a scene, and padded entries, enter as nothing
    changed["scene"][:, -2:] = 100.0
    after = objective(changed, step=0)
    assert all(torch.equal(terms[k], after[k]) for k in terms)
    # the scene's own target: only the scene visible in the EMA encoder, so it moves with the scene alone
    moved = {**batch, "scene": batch["scene"] + 1.0 * batch["scene_mask"]}
    targets, targets_moved = objective.targets(batch), objective.targets(moved)
    assert not torch.equal(targets["s"][:40], targets_moved["s"][:40])
    assert torch.equal(targets["m"], targets_moved["m"]) and torch.equal(targets["v"], targets_moved["v"])


def test_the_objective_with_a_scene_trains_and_learns_to_predict_the_scene_target():
    objective = _scene_objective()
    batch = _scene_batch()
    optimizer = torch.optim.AdamW([p for p in objective.parameters() if p.requires_grad], lr=3e-3)
    first = None
    for step in range(30):
        terms = objective(batch, step)
        optimizer.zero_grad()
        terms["loss"].backward()
        if step == 0:
            first = float(terms["pred_s"].detach())
            assert objective.heads["s"][1].weight.grad.abs().sum() > 0 and objective.fuser.proj_s.grad.abs().sum() > 0
        optimizer.step()
    assert float(objective(batch, 30)["pred_s"]) < 0.5 * first  # h_s(z^(\s)) predicts the scene's EMA target
    predictors = objective.predictors()
    assert set(predictors.heads) == {"v", "m", "e", "s"} and predictors.moments.mean.shape[0] == 4


def test_without_a_scene_nothing_of_the_scene_is_computed():
    objective = _objective()
    assert objective.modalities == ("v", "m", "e")
    terms = objective(_scene_batch(scene_dim=7), step=0)  # a batch with a scene, an encoder without
    assert not any(k.endswith("_s") or "_s_" in k for k in terms)
    assert torch.equal(terms["loss"], objective(_batch(), step=0)["loss"])


def test_subsets_with_a_scene_draw_from_the_fourteen_subsets():
    objective = _scene_objective(hidden_sets="subsets", subset_draws=3, target_norm="batch")
    batch = _scene_batch(b=64)
    ctx = objective.fuser.embed(*[batch[k] for k in ("vision_tokens", "motor", "motor_mask", "ee", "ee_mask", "scene", "scene_mask")])
    _, drawn = objective.online_latents(ctx, step=5)
    codes = (drawn["hidden"].long() * torch.tensor([1, 2, 4, 8])).sum(-1)
    assert drawn["hidden"].shape == (3, 64, 4) and len(set(codes.flatten().tolist())) == 14
    assert torch.isfinite(objective(batch, step=5)["pred_s"])
