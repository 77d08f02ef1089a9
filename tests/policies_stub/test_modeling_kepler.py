"""KeplerPolicy: frozen encoder, trainable head, action queue, self-contained strict checkpoints."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from lerobot.policies.factory import make_policy, make_pre_post_processors
from safetensors.torch import load_file, save_file

from lerobot_kepler import KeplerEncoder
from lerobot_kepler.spec import features as kf
from lerobot_policy_kepler import KeplerConfig, KeplerPolicy

CHUNK = 4


def _make(encoder_path, open_dataset, **overrides):
    config = KeplerConfig(encoder_path=str(encoder_path), device="cpu", chunk_size=CHUNK, n_action_steps=2, **overrides)
    meta = open_dataset().meta
    return make_policy(config, ds_meta=meta), meta


def _batch(open_dataset, config, indices=(0, 3, 11)):
    dataset = open_dataset(config.action_delta_indices)
    return torch.utils.data.default_collate([dataset[i] for i in indices])


@pytest.fixture(scope="module")
def policy_and_meta(encoder_dir, open_dataset):
    return _make(encoder_dir, open_dataset)


def test_reads_only_camera_and_state_and_records_the_encoder_config(policy_and_meta, encoder_dir):
    policy, _ = policy_and_meta
    assert set(policy.config.input_features) == {kf.IMAGE, kf.STATE}  # not ee_window, force_torque, ...
    assert policy.config.encoder_config == KeplerEncoder.from_pretrained(encoder_dir).config.to_dict()


def test_training_moves_the_head_only(policy_and_meta, open_dataset):
    policy, meta = policy_and_meta
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    batch = pre(_batch(open_dataset, policy.config))
    encoder_before = {k: v.clone() for k, v in policy.encoder.state_dict().items()}
    head_before = {k: v.clone() for k, v in policy.head.state_dict().items()}
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    policy.train()
    assert not policy.encoder.training and policy.head.training
    loss, info = policy.forward(batch)
    loss.backward()
    optimizer.step()
    assert torch.isfinite(loss) and info["l1_loss"] == pytest.approx(loss.item())
    assert all(p.grad is None for p in policy.encoder.parameters())
    assert all(torch.equal(v, encoder_before[k]) for k, v in policy.encoder.state_dict().items())
    assert any(not torch.equal(v, head_before[k]) for k, v in policy.head.state_dict().items())


def test_head_learns_from_z_v_against_an_identical_frames_control(encoder_dir, open_dataset):
    """Four frames with four different targets: fit only if z_v tells the frames apart. Control: the
    same four targets behind one repeated frame can at best reach their mean (L1 floor > 0)."""
    gen = torch.Generator().manual_seed(0)
    distinct = torch.rand(4, 3, 48, 64, generator=gen)
    targets = torch.randn(4, CHUNK, kf.STATE_DIM, generator=gen)

    def final_loss(images):
        torch.manual_seed(0)
        policy, _ = _make(encoder_dir, open_dataset, use_state=False, dropout=0.0)
        batch = {kf.IMAGE: images, kf.ACTION: targets, "action_is_pad": torch.zeros(4, CHUNK, dtype=torch.bool)}
        optimizer = torch.optim.Adam(policy.get_optim_params(), lr=1e-2)
        policy.train()
        for _ in range(60):
            loss, _ = policy.forward(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        return loss.item()

    learned, control = final_loss(distinct), final_loss(distinct[:1].expand(4, -1, -1, -1))
    assert learned < 0.25 * control, (learned, control)


def test_select_action_serves_the_chunk_then_replans(policy_and_meta, open_dataset):
    policy, meta = policy_and_meta
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    obs = pre({k: v for k, v in _batch(open_dataset, policy.config, indices=(5,)).items() if k.startswith("observation")})
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (1, CHUNK, kf.STATE_DIM)
    policy.reset()
    first, second = policy.select_action(obs), policy.select_action(obs)
    torch.testing.assert_close(first, chunk[:, 0])
    torch.testing.assert_close(second, chunk[:, 1])
    assert len(policy._action_queue) == 0  # n_action_steps=2 served; the next call predicts again
    torch.testing.assert_close(policy.select_action(obs), chunk[:, 0])


def test_checkpoint_is_self_contained_and_reloads_identically(encoder_dir, open_dataset, tmp_path):
    own_encoder = shutil.copytree(encoder_dir, tmp_path / "encoder")
    policy, meta = _make(own_encoder, open_dataset)
    policy.save_pretrained(tmp_path / "policy")
    shutil.rmtree(own_encoder)  # reload must not need encoder_path any more
    reloaded = KeplerPolicy.from_pretrained(tmp_path / "policy")
    assert not reloaded.training and not any(p.requires_grad for p in reloaded.encoder.parameters())
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    batch = pre(_batch(open_dataset, policy.config))
    policy.eval()
    torch.testing.assert_close(reloaded.predict_action_chunk(batch), policy.predict_action_chunk(batch), rtol=0, atol=0)


def test_checkpoint_with_a_missing_weight_is_an_error(policy_and_meta, tmp_path):
    policy, _ = policy_and_meta
    policy.save_pretrained(tmp_path)
    weights = tmp_path / "model.safetensors"
    state = load_file(str(weights))
    dropped = next(k for k in state if k.startswith("encoder.fuser."))
    del state[dropped]
    save_file(state, str(weights))
    with pytest.raises(ValueError, match=rf"model\.safetensors.*{dropped}"):
        KeplerPolicy.from_pretrained(tmp_path)


def test_missing_inputs_are_reported(encoder_dir, open_dataset):
    with pytest.raises(ValueError, match="encoder_path"):
        _make("", open_dataset)
    with pytest.raises(ValueError, match="observation.images.wrist"):
        _make(encoder_dir, open_dataset, camera_key="observation.images.wrist")


def test_a_checkpoint_saved_before_the_head_option_loads_as_the_mlp(policy_and_meta, open_dataset, tmp_path):
    """config.json of a policy saved before `head` and the token head's options existed: the MLP, unchanged."""
    policy, meta = policy_and_meta
    policy.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    for added in ("head", "tokens_key", "dim_model", "n_heads", "n_decoder_layers", "dim_feedforward"):
        del config[added]
    (tmp_path / "config.json").write_text(json.dumps(config))
    reloaded = KeplerPolicy.from_pretrained(tmp_path)
    assert reloaded.config.head == "mlp" and isinstance(reloaded.head, torch.nn.Sequential)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    batch = pre(_batch(open_dataset, policy.config))
    policy.eval()
    torch.testing.assert_close(reloaded.predict_action_chunk(batch), policy.predict_action_chunk(batch), rtol=0, atol=0)
