"""Kepler encoders downloaded from a (locally served) hub load exactly as from their folders."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import torch

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder

REPO_ID = "kepler-tests/tiny-encoder"


def _saved_encoder(folder: Path, seed: int) -> Path:
    torch.manual_seed(seed)  # the fuser's init; the backbone follows backbone_seed (64 px: 16 tokens, cheap)
    KeplerEncoder(KeplerEncoderConfig.tiny(backbone_seed=seed, image_size=64)).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def two_versions(tmp_path_factory):
    """Two different saved encoders: the first is published and tagged v1, the second on top of it."""
    base = tmp_path_factory.mktemp("encoders")
    return _saved_encoder(base / "v1", seed=1), _saved_encoder(base / "v2", seed=2)


@pytest.fixture(scope="module")
def images():
    return torch.randint(0, 256, (3, 3, 96, 128), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))


def _z_v(encoder: KeplerEncoder, images: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return encoder.encode_images(images)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_download_by_branch_tag_and_commit_matches_local_folders(local_hub, two_versions, images, tmp_path):
    v1, v2 = two_versions
    commit_v1 = local_hub.publish(v1, REPO_ID, tag="v1", message="v1")
    commit_v2 = local_hub.publish(v2, REPO_ID, message="v2")
    assert commit_v1 != commit_v2

    expected_v1, expected_v2 = _z_v(KeplerEncoder.from_pretrained(v1), images), _z_v(KeplerEncoder.from_pretrained(v2), images)
    assert not torch.equal(expected_v1, expected_v2)  # the versions are distinguishable, bit for bit as compared below

    assert torch.equal(_z_v(KeplerEncoder.from_pretrained(REPO_ID), images), expected_v2)  # main = newest
    assert torch.equal(_z_v(KeplerEncoder.from_pretrained(REPO_ID, revision="v1"), images), expected_v1)
    assert torch.equal(_z_v(KeplerEncoder.from_pretrained(REPO_ID, revision=commit_v1), images), expected_v1)

    # The bytes really came through the hub cache, per commit.
    snapshots = tmp_path / "hf-cache" / f"models--{REPO_ID.replace('/', '--')}" / "snapshots"
    assert {p.name for p in snapshots.iterdir()} == {commit_v1, commit_v2}
    assert _sha256(snapshots / commit_v1 / "model.safetensors") == _sha256(v1 / "model.safetensors")


def test_unknown_repo_is_one_error_naming_the_repo_id(local_hub):
    from lerobot_kepler.model.hub import HubError

    with pytest.raises(HubError, match="kepler-tests/no-such-encoder") as info:
        KeplerEncoder.from_pretrained("kepler-tests/no-such-encoder")
    assert "\n" not in str(info.value)


def test_policy_encoder_path_may_be_a_repo_id_and_its_checkpoint_needs_no_hub(local_hub, two_versions, images, tmp_path, monkeypatch):
    """--policy.encoder_path=<repo id> (+ encoder_revision): the encoder comes through the hub once; the
    saved policy then reloads with the hub unreachable."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot_policy_kepler import KeplerConfig, KeplerPolicy

    from lerobot_kepler.spec import features as kf

    v1, v2 = two_versions
    repo_id = "kepler-tests/policy-encoder"
    local_hub.publish(v1, repo_id, tag="v1")
    local_hub.publish(v2, repo_id)
    config = KeplerConfig(
        encoder_path=repo_id, encoder_revision="v1", device="cpu", use_state=False,
        input_features={kf.IMAGE: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 96, 128))},
        output_features={kf.ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(kf.STATE_DIM,))},
    )
    policy = KeplerPolicy(config)
    assert torch.equal(_z_v(policy.encoder, images), _z_v(KeplerEncoder.from_pretrained(v1), images))

    policy.save_pretrained(tmp_path / "policy")
    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_OFFLINE", True)
    reloaded = KeplerPolicy.from_pretrained(tmp_path / "policy")
    batch = {kf.IMAGE: images.float() / 255}
    policy.eval()
    assert torch.equal(reloaded.predict_action_chunk(batch), policy.predict_action_chunk(batch))
