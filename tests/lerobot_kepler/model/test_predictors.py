"""The predictors that travel with an encoder: running target moments, and errors in target-variance units."""

import inspect

import torch

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.predictors import Predictors, TargetMoments, load_predictors, save_predictors, standardise

from ... import tolerances as tol


def test_running_moments_average_the_batches_then_follow_them():
    moments = TargetMoments(4)
    g = torch.Generator().manual_seed(0)
    batches = [3.0 + 2.0 * torch.randn(64, 4, generator=g) for _ in range(5)]
    for b in batches:
        moments.update("m", b.mean(0), b.var(0, unbiased=False), torch.tensor([64.0]))
    expected_mean = torch.stack([b.mean(0) for b in batches]).mean(0)  # a plain average, no pull towards the initial 0
    # each update is a lerp by 1 / (count + 1) (a division and three operations) of values within the batches' means;
    # the plain average sums 5 of them and divides
    rounding = tol.rounded(expected_mean.abs().max(), torch.float32, roundings=4 * len(batches) + len(batches) + 1).item()
    torch.testing.assert_close(moments.mean[1], expected_mean, rtol=0, atol=rounding)
    before = moments.mean[1].clone()
    moments.update("m", torch.full((4,), 100.0), torch.ones(4), torch.tensor([0.0]))  # a batch without the modality
    assert torch.equal(moments.mean[1], before)  # a lerp by 0
    assert torch.equal(moments.mean[0], torch.zeros(4)) and moments.count.tolist() == [0.0, 5.0, 0.0]


def test_error_is_in_units_of_the_target_variance_for_both_head_kinds():
    """A raw-target head and a standardised-target head that make the same mistake score the same."""
    config = KeplerEncoderConfig(vision_dim=8, dim=16, heads=2)
    raw, std = Predictors(config, target_norm="none"), Predictors(config, target_norm="batch")
    for p in (raw, std):
        p.moments.mean[1], p.moments.var[1] = 5.0, 9.0
    std.heads.load_state_dict(raw.heads.state_dict())
    latent, target = torch.randn(6, 16), 5.0 + 3.0 * torch.randn(6, 16)
    with torch.no_grad():  # make the standardised head predict exactly the raw head's output, standardised
        last = std.heads["m"][-1]
        last.weight /= 3.0
        last.bias.copy_((last.bias - 5.0) / 3.0)
    prediction = raw.heads["m"](latent)
    expected = ((prediction - target) / 3.0).square().mean(-1)
    # error() standardises by (x - 5) / (3 + eps): in float32 each standardised value is within a few roundings of
    # its size |x - 5| / 3, which the difference e and its square carry into the mean as 2 |e| times that.
    eps = inspect.signature(standardise).parameters["eps"].default
    e, size = (prediction - target).abs() / 3.0, ((prediction - 5.0).abs() + (target - 5.0).abs()) / 3.0
    # The standardised head's output is (p - 5) / 3 against the raw head's (p - 5) / (3 + eps), with its weights and
    # bias divided by 3 (one rounding each, carried through its dot product of the hidden width)
    hidden, output = raw.heads["m"][:-1](latent), raw.heads["m"][-1]
    head = (hidden.abs() @ output.weight.abs().T + output.bias.abs() + 5.0) / 3.0
    moved = size * eps / 3.0 + tol.rounded(size, torch.float32, roundings=6) + tol.summed(hidden.shape[-1] + 2, head, torch.float32)
    assert ((raw.error("m", latent, target) - std.error("m", latent, target)).abs() <= (moved * (2 * e + moved)).mean(-1)).all()
    # exactly, error() is (3 / (3 + eps))^2 times `expected`
    bound = expected * (1 - (3.0 / (3.0 + eps)) ** 2) + tol.rounded(2 * (e * size).mean(-1) + expected, torch.float32, roundings=6)
    assert ((raw.error("m", latent, target) - expected).abs() <= bound).all()


def test_moments_and_target_norm_round_trip(tmp_path):
    config = KeplerEncoderConfig(vision_dim=8, dim=16, heads=2)
    p = Predictors(config, target_norm="batch")
    p.moments.update("e", torch.arange(16.0), torch.full((16,), 4.0), torch.tensor([10.0]))
    save_predictors(tmp_path, p)
    loaded = load_predictors(tmp_path, config)
    assert loaded.target_norm == "batch"
    assert torch.equal(loaded.moments.mean, p.moments.mean) and torch.equal(loaded.moments.var, p.moments.var)


def test_the_predictors_of_a_scene_encoder_travel_with_a_head_and_moments_for_the_scene(tmp_path):
    config = KeplerEncoderConfig(vision_dim=16, dim=16, heads=2, scene_dim=4)
    predictors = Predictors(config)
    predictors.moments.update("s", torch.full((16,), 2.0), torch.full((16,), 3.0), torch.ones(1))
    save_predictors(tmp_path, predictors)
    loaded = load_predictors(tmp_path, config)
    assert set(loaded.heads) == {"v", "m", "e", "s"} and torch.equal(loaded.moments.mean[3], torch.full((16,), 2.0))
    without = Predictors(KeplerEncoderConfig(vision_dim=16, dim=16, heads=2))
    assert set(without.heads) == {"v", "m", "e"} and without.moments.mean.shape == (3, 16)  # old monitor files load as before
