"""KeplerEncoder's pretrained-model API is huggingface_hub's PyTorchModelHubMixin: save -> load round trips
(folder and locally served hub), strict loading, push_to_hub to the local hub, the old keywords for one release."""

from __future__ import annotations

import json
import warnings

import pytest
import timm
import torch
from huggingface_hub import ModelCard, PyTorchModelHubMixin
from safetensors.torch import load_file, save_file

from lerobot_kepler import KeplerEncoder, KeplerEncoderConfig

DATASETS = ["pusht_converted"]


@pytest.fixture(scope="module")
def encoder() -> KeplerEncoder:
    torch.manual_seed(3)
    return KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64, backbone_seed=3, trained_datasets=DATASETS)).eval()


@pytest.fixture(scope="module")
def images():
    return torch.randint(0, 256, (3, 3, 80, 96), dtype=torch.uint8, generator=torch.Generator().manual_seed(1))


def _z(encoder: KeplerEncoder, images: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return encoder.encode_images(images)


def test_the_encoder_is_a_pytorch_model_hub_mixin():
    assert issubclass(KeplerEncoder, PyTorchModelHubMixin)


def test_folder_and_hub_round_trips_give_identical_outputs(local_hub, encoder, images, tmp_path):
    folder = encoder.save_pretrained(tmp_path / "encoder")
    assert {p.name for p in folder.iterdir()} == {"config.json", "model.safetensors", "README.md"}
    assert KeplerEncoder.from_pretrained(folder).config == encoder.config
    assert torch.equal(_z(KeplerEncoder.from_pretrained(folder), images), _z(encoder, images))
    commit = local_hub.publish(folder, "kepler-tests/round-trip")
    from_hub = KeplerEncoder.from_pretrained("kepler-tests/round-trip", revision=commit, cache_dir=tmp_path / "cache")
    assert from_hub.config == encoder.config and torch.equal(_z(from_hub, images), _z(encoder, images))
    assert any((tmp_path / "cache").rglob("model.safetensors"))  # the mixin's cache_dir reached the download
    # local_files_only: the cached snapshot loads with the hub out of reach
    cached = KeplerEncoder.from_pretrained("kepler-tests/round-trip", revision=commit, cache_dir=tmp_path / "cache", local_files_only=True)
    assert torch.equal(_z(cached, images), _z(encoder, images))


def test_strict_loading_refuses_a_mismatched_file_naming_it(local_hub, encoder, tmp_path):
    folder = encoder.save_pretrained(tmp_path / "encoder")
    state = load_file(str(folder / "model.safetensors"))
    state["fuser.queries"] = state["fuser.queries"][:-1]
    save_file(state, str(folder / "model.safetensors"))
    with pytest.raises(ValueError, match=r"model\.safetensors: checkpoint does not match the config: wrong shapes fuser\.queries") as err:
        KeplerEncoder.from_pretrained(folder)
    assert str(folder / "model.safetensors") in str(err.value)
    local_hub.publish(folder, "kepler-tests/mismatched")
    with pytest.raises(ValueError, match=r"kepler-tests--mismatched.*model\.safetensors: checkpoint does not match"):
        KeplerEncoder.from_pretrained("kepler-tests/mismatched")
    with pytest.raises(ValueError, match="strict=False"):
        KeplerEncoder.from_pretrained(folder, strict=False)


def test_push_to_hub_uploads_what_loads_back(writable_hub, encoder, images):
    url = encoder.push_to_hub("kepler-tests/pushed", commit_message="first encoder")
    assert url.oid and "kepler-tests/pushed" in url
    reloaded = KeplerEncoder.from_pretrained("kepler-tests/pushed")
    assert reloaded.config == encoder.config and torch.equal(_z(reloaded, images), _z(encoder, images))
    card = ModelCard.load("kepler-tests/pushed")  # through the hub; the upload passed its /api/validate-yaml
    assert card.data.datasets == DATASETS and card.data.license == "apache-2.0"
    assert 'KeplerEncoder.from_pretrained("kepler-tests/pushed")' in card.text
    repo = writable_hub.repo("kepler-tests", "pushed")
    assert writable_hub.git(repo, "log", "-1", "--format=%s") == "first encoder"


def test_save_pretrained_push_and_a_slim_push(writable_hub, images, tmp_path):
    config = KeplerEncoderConfig.tiny(image_size=64)
    donor = timm.create_model(config.backbone, pretrained=False, num_classes=0, **config.backbone_kwargs)
    weights = tmp_path / "vit.safetensors"
    save_file({k: v.contiguous() for k, v in donor.state_dict().items()}, str(weights))
    slim = KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64, backbone_weights=str(weights))).eval()
    slim.save_pretrained(tmp_path / "slim", include_backbone=False, push_to_hub=True, repo_id="kepler-tests/slim")
    repo = writable_hub.repo("kepler-tests", "slim")
    assert not any(k.startswith("backbone.") for k in load_file(str(repo / "model.safetensors")))  # the push kept the option
    assert (repo / "model.safetensors").read_bytes() == (tmp_path / "slim" / "model.safetensors").read_bytes()
    assert torch.equal(_z(KeplerEncoder.from_pretrained("kepler-tests/slim"), images), _z(slim, images))
    slim.push_to_hub("kepler-tests/slim-full")  # the default file is self-contained
    assert any(k.startswith("backbone.") for k in load_file(str(writable_hub.repo("kepler-tests", "slim-full") / "model.safetensors")))


def test_the_hubs_metadata_check_refuses_a_bad_card(writable_hub):
    """The push above passed the writable hub's /api/validate-yaml, which can refuse (huggingface_hub posts
    every README.md it commits there)."""
    from huggingface_hub import HfApi

    api = HfApi()
    api.create_repo("kepler-tests/bad-card")
    with pytest.raises(ValueError, match="pipeline_tag 'no-such-task' is not a hub task"):
        api.upload_file(path_or_fileobj=b"---\npipeline_tag: no-such-task\n---\n", path_in_repo="README.md", repo_id="kepler-tests/bad-card")


def test_the_config_argument_may_only_repeat_the_encoders_own(encoder, tmp_path):
    encoder.save_pretrained(tmp_path / "same", config=encoder.config)
    with pytest.raises(ValueError, match="differs from the encoder's own config"):
        encoder.save_pretrained(tmp_path / "other", config={**encoder.config.to_dict(), "dim": 32, "heads": 4})


def test_the_old_keywords_still_work_with_a_warning(encoder, images, tmp_path):
    with pytest.warns(FutureWarning, match=r"save_pretrained\(directory=...\) is deprecated"):
        folder = encoder.save_pretrained(directory=tmp_path / "old")
    with pytest.warns(FutureWarning, match=r"from_pretrained\(name_or_path=...\) is deprecated"):
        reloaded = KeplerEncoder.from_pretrained(name_or_path=folder)
    assert torch.equal(_z(reloaded, images), _z(encoder, images))
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)  # the new names do not warn
        KeplerEncoder.from_pretrained(encoder.save_pretrained(tmp_path / "new"), map_location="cpu")
    with pytest.raises(TypeError, match="both"):
        KeplerEncoder.from_pretrained(folder, name_or_path=folder)


def test_a_checkpoint_written_before_the_mixin_loads(tmp_path, encoder, images):
    """The files of a checkpoint as the hand-written save made them (its card had no license): the same load."""
    folder = encoder.save_pretrained(tmp_path / "old")
    (folder / "README.md").write_text("---\nlibrary_name: lerobot-kepler\ntags: [robotics, lerobot, kepler-encoder, multimodal]\n---\n# Kepler encoder\n")
    config = json.loads((folder / "config.json").read_text())
    del config["trained_datasets"]  # a field the old config.json never had
    (folder / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True))
    reloaded = KeplerEncoder.from_pretrained(folder)
    assert reloaded.config.trained_datasets is None and torch.equal(_z(reloaded, images), _z(encoder, images))
