"""head="tokens": action queries attend to the frozen Kepler tokens, read live from the camera or from a dataset
column; only the head trains, it learns from what the tokens carry, and checkpoints reload bit for bit."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from draccus.utils import ParsingError
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_kepler.latent_step import KeplerLatentProcessorStep
from lerobot_kepler.spec import features as kf
from lerobot_policy_kepler import KeplerConfig, KeplerPolicy
from lerobot_policy_kepler.token_head import TokenHead

CHUNK = 4
STEPS = 100
BAD_HEAD = "kepler policy: --policy.head='transformer' is not one of mlp, tokens"
TINY = {"dim_model": 32, "n_heads": 2, "n_decoder_layers": 1, "dim_feedforward": 64}


def _tokens_policy(encoder_dir, meta, **overrides) -> KeplerPolicy:
    config = KeplerConfig(encoder_path=str(encoder_dir), device="cpu", head="tokens", chunk_size=CHUNK, n_action_steps=2,
                          **{**TINY, **overrides})
    return make_policy(config, ds_meta=meta)


def _camera_batch(open_dataset, policy, indices=(0, 3, 11)) -> dict:
    dataset = open_dataset(policy.config.action_delta_indices)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=dataset.meta.stats)
    return pre(torch.utils.data.default_collate([dataset[i] for i in indices]))


@pytest.fixture(scope="module")
def tokens_meta(tokens_dataset_root):
    return LeRobotDataset("local/kepler_tokens_tiny", root=tokens_dataset_root).meta


@pytest.mark.parametrize("use_state", [True, False])
def test_predicts_a_chunk_from_the_camera_with_and_without_state(encoder_dir, open_dataset, use_state):
    policy = _tokens_policy(encoder_dir, open_dataset().meta, use_state=use_state)
    assert set(policy.config.input_features) == {kf.IMAGE} | ({kf.STATE} if use_state else set())
    assert isinstance(policy.head, TokenHead) and (policy.head.state_to_memory is not None) == use_state
    chunk = policy.predict_action_chunk(_camera_batch(open_dataset, policy))
    assert chunk.shape == (3, CHUNK, kf.STATE_DIM) and torch.isfinite(chunk).all()


def test_the_head_gets_gradients_and_the_frozen_encoder_none(encoder_dir, open_dataset):
    policy = _tokens_policy(encoder_dir, open_dataset().meta)
    batch = _camera_batch(open_dataset, policy)
    policy.train()
    assert not policy.encoder.training and policy.head.training
    loss, info = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and info["l1_loss"] == pytest.approx(loss.item())
    assert all(p.grad is None for p in policy.encoder.parameters())
    head = dict(policy.head.named_parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in head.values()), [k for k, p in head.items() if p.grad is None]
    assert {id(p) for p in policy.get_optim_params()} == {id(p) for p in head.values()}


def test_checkpoint_reloads_identically(encoder_dir, open_dataset, tmp_path):
    policy = _tokens_policy(encoder_dir, open_dataset().meta)
    policy.save_pretrained(tmp_path)
    reloaded = KeplerPolicy.from_pretrained(tmp_path)
    assert reloaded.config.head == "tokens" and isinstance(reloaded.head, TokenHead)
    assert reloaded.state_dict().keys() == policy.state_dict().keys()
    assert all(torch.equal(v, policy.state_dict()[k]) for k, v in reloaded.state_dict().items())
    batch = _camera_batch(open_dataset, policy)
    policy.eval()
    torch.testing.assert_close(reloaded.predict_action_chunk(batch), policy.predict_action_chunk(batch), rtol=0, atol=0)


def test_a_bad_head_name_is_refused_in_one_line():
    with pytest.raises(ParsingError) as refused:
        KeplerConfig(head="transformer")
    assert str(refused.value) == BAD_HEAD


@pytest.mark.slow
def test_lerobot_train_prints_the_bad_head_line_before_reading_data():
    """draccus, LeRobot's parser, would print "Couldn't instantiate class" in place of a ValueError's message."""
    done = subprocess.run([str(Path(sys.executable).with_name("lerobot-train")), "--policy.type=kepler",
                           "--policy.head=transformer", "--dataset.repo_id=local/none"],
                          capture_output=True, text=True, timeout=120, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert done.returncode != 0 and BAD_HEAD in done.stderr, done.stderr[-2000:]


def test_a_token_column_replaces_the_camera_and_is_not_normalised(encoder_dir, tokens_meta, tokens_dataset_root, tmp_path):
    # LeRobot types the column STATE (every non-camera observation.*), which this config normalises mean/std,
    # and its stats have one mean and std per channel, over frames and tokens.
    assert dataset_to_policy_features(tokens_meta.features)[kf.KEPLER_TOKENS].type is FeatureType.STATE
    assert tokens_meta.stats[kf.KEPLER_TOKENS]["std"].shape == (64,)
    policy = _tokens_policy(encoder_dir, tokens_meta)
    assert set(policy.config.input_features) == {kf.KEPLER_TOKENS, kf.STATE}
    assert policy.config.input_features[kf.KEPLER_TOKENS].type is FeatureType.ENV
    dataset = LeRobotDataset("local/kepler_tokens_tiny", root=tokens_dataset_root,
                             delta_timestamps={kf.ACTION: [i / tokens_meta.fps for i in policy.config.action_delta_indices]})
    raw = torch.utils.data.default_collate([dataset[i] for i in (0, 5, 12)])
    pre, post = make_pre_post_processors(policy.config, dataset_stats=tokens_meta.stats)
    batch = pre(raw)
    assert torch.equal(batch[kf.KEPLER_TOKENS], raw[kf.KEPLER_TOKENS])
    assert not torch.equal(batch[kf.STATE], raw[kf.STATE])  # the state is normalised, as before
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (3, CHUNK, kf.STATE_DIM)

    # As lerobot-eval loads it: the saved normaliser still leaves the tokens alone.
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    reloaded = KeplerPolicy.from_pretrained(tmp_path)
    reloaded_pre, _ = make_pre_post_processors(reloaded.config, pretrained_path=str(tmp_path))
    assert reloaded.config.input_features[kf.KEPLER_TOKENS].type is FeatureType.ENV
    assert torch.equal(reloaded_pre(raw)[kf.KEPLER_TOKENS], raw[kf.KEPLER_TOKENS])
    torch.testing.assert_close(reloaded.predict_action_chunk(reloaded_pre(raw)), chunk, rtol=0, atol=0)


def test_a_column_trained_policy_acts_on_the_camera_with_the_same_tokens(encoder_dir, open_dataset, tokens_meta):
    """At evaluation the env gives the camera, not the column: the policy computes the tokens itself, and the
    `kepler_latent` step (tokens_key) in its preprocessor gives the same tokens, so the same actions."""
    policy = _tokens_policy(encoder_dir, tokens_meta).eval()
    assert kf.IMAGE not in policy.config.input_features
    camera = _camera_batch(open_dataset, policy)
    assert kf.KEPLER_TOKENS not in camera
    step = KeplerLatentProcessorStep(encoder_path=str(encoder_dir), camera_key=kf.IMAGE, tokens_key=kf.KEPLER_TOKENS)
    with_step = step.observation(dict(camera))
    with torch.no_grad():
        column = {kf.STATE: camera[kf.STATE], kf.KEPLER_TOKENS: policy.encoder.encode_tokens(camera[kf.IMAGE])}
    torch.testing.assert_close(with_step[kf.KEPLER_TOKENS], column[kf.KEPLER_TOKENS], rtol=0, atol=0)
    actions = policy.predict_action_chunk(column)
    torch.testing.assert_close(policy.predict_action_chunk(camera), actions, rtol=0, atol=0)
    torch.testing.assert_close(policy.predict_action_chunk(with_step), actions, rtol=0, atol=0)
    with pytest.raises(KeyError, match=kf.KEPLER_TOKENS):
        policy.predict_action_chunk({kf.STATE: camera[kf.STATE]})


def test_a_column_from_another_encoder_is_refused(encoder_dir):
    config = KeplerConfig(encoder_path=str(encoder_dir), device="cpu", head="tokens", use_state=False, **TINY,
                          input_features={kf.KEPLER_TOKENS: PolicyFeature(type=FeatureType.STATE, shape=(16, 64))},
                          output_features={kf.ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(kf.STATE_DIM,))})
    with pytest.raises(ValueError, match=r"\(16, 64\) but the encoder gives \[M, d\] = \[8, 64\]"):
        KeplerPolicy(config)


def test_the_head_learns_from_the_tokens_against_a_zero_tokens_control(encoder_dir, open_dataset):
    """Four frames with four different targets: fit only if the tokens tell the frames apart. Control: the same
    head and targets with the tokens replaced by zeros sees four identical inputs, so it can at best predict the
    targets' per-coordinate median (an L1 floor well above 0). STEPS is where the fit is at a tenth of the start
    (the tiny random encoder's tokens differ little between frames)."""
    gen = torch.Generator().manual_seed(0)
    frames = torch.rand(4, 3, 48, 64, generator=gen)
    targets = torch.randn(4, CHUNK, kf.STATE_DIM, generator=gen)
    meta = open_dataset().meta
    floor = (targets - targets.median(0).values).abs().mean().item()

    def losses(zero_tokens: bool) -> tuple[float, float]:
        torch.manual_seed(0)
        # The default head (not TINY) at the preset learning rate: what a user trains.
        config = KeplerConfig(encoder_path=str(encoder_dir), device="cpu", head="tokens", chunk_size=CHUNK, n_action_steps=CHUNK,
                              use_state=False, dropout=0.0)
        policy = make_policy(config, ds_meta=meta)
        with torch.no_grad():
            tokens = policy.encoder.encode_tokens(frames)
        batch = {kf.KEPLER_TOKENS: torch.zeros_like(tokens) if zero_tokens else tokens, kf.ACTION: targets,
                 "action_is_pad": torch.zeros(4, CHUNK, dtype=torch.bool)}
        optimizer = torch.optim.Adam(policy.get_optim_params(), lr=config.optimizer_lr)
        policy.train()
        start = policy.forward(batch)[0].item()
        for _ in range(STEPS):
            loss, _ = policy.forward(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        return start, policy.forward(batch)[0].item()

    (start, learned), (_, control) = losses(zero_tokens=False), losses(zero_tokens=True)
    assert control > 0.9 * floor, (control, floor)  # the control cannot beat the constant predictor
    assert learned < 0.25 * start and learned < 0.25 * control, (start, learned, control)
