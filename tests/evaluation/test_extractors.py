"""Feature-spec parsing and the extraction cache."""

import numpy as np
import pytest
import torch

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.evaluation.extractors import (CallableFeature, KeplerLatents, PTViT, by_seed, extract,
                                                  parse_features)
from lerobot_kepler.model.modeling_kepler import KeplerEncoder

from .. import tolerances as tol


@pytest.fixture(scope="module")
def seed_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("seeds")
    for seed in (0, 1):
        torch.manual_seed(seed)
        KeplerEncoder(KeplerEncoderConfig.tiny()).save_pretrained(root / f"seed{seed}")
    return root


def test_parse_features_names_roles_seeds_and_shares_the_backbone(seed_dirs):
    extractors, derived = parse_features(f"spec_ur5=kepler:{seed_dirs},ptvit,pca64")
    kepler = [e for e in extractors if isinstance(e, KeplerLatents)]
    assert [e.outputs[0] for e in kepler] == ["spec_ur5.z_v#0", "spec_ur5.z_v#1"]
    ptvit = [e for e in extractors if isinstance(e, PTViT)]
    assert len(ptvit) == 1 and ptvit[0].backbone is kepler[0].backbone  # the encoder's own frozen backbone
    assert derived == [("pca64", "pca64")]
    with pytest.raises(ValueError, match="unknown kind 'clip'"):
        parse_features("clip")


def test_weight_shuffled_control_keeps_each_tensors_values_but_not_their_places(seed_dirs):
    encoder_dir = seed_dirs / "seed0"
    (plain,), _ = parse_features(f"kepler:{encoder_dir}")
    (shuffled,), _ = parse_features(f"export_shuffled=shuffled:{encoder_dir}")
    assert shuffled.outputs[0] == "export_shuffled.z_v#0" and shuffled.cache_key != plain.cache_key
    for (name, a), b in zip(plain.encoder.fuser.named_parameters(), shuffled.encoder.fuser.parameters()):
        assert torch.equal(a.flatten().sort().values, b.flatten().sort().values), name  # same values ...
        assert len(a.unique()) == 1 or not torch.equal(a, b), name  # ... elsewhere (a constant tensor stays itself)
    assert all(torch.equal(a, b) for a, b in zip(plain.backbone.parameters(), shuffled.backbone.parameters()))
    tokens = torch.randn(3, 196, plain.encoder.config.vision_dim)
    z, z_shuffled = (e(tokens, None, None) for e in (plain, shuffled))
    assert not torch.equal(z["kepler.z_v#0"], z_shuffled["export_shuffled.z_v#0"])  # the same computation, other weights


def test_extract_streams_every_row_and_reuses_the_cache(tiny_converted_root, seed_dirs, tmp_path):
    data = load_dataset(tiny_converted_root / "rh20t_cfg3")
    calls = []

    def brightness(images):
        calls.append(len(images))
        return images.float().mean((1, 2))

    extractors = [KeplerLatents(seed_dirs / "seed0"), CallableFeature("bright", brightness, version="1")]
    first = extract(data, extractors, cache_dir=tmp_path, batch_size=16)
    assert sum(calls) == len(data)
    assert first["kepler.z_v#0"].shape == (len(data), 64) and first["bright"].shape == (len(data), 3)
    # state visible changes the latent: the same tokens under other masks differ by more than the fuser's rounding
    z, z_v = first["kepler.z#0"], first["kepler.z_v#0"]
    assert np.abs(z - z_v).max() > tol.encoder_outputs(np.abs(z).max(), extractors[0].encoder, images=False)
    renamed = [KeplerLatents(seed_dirs / "seed0", name="other"), extractors[1]]
    second = extract(data, renamed, cache_dir=tmp_path)
    assert sum(calls) == len(data)  # served from the cache
    np.testing.assert_array_equal(second["other.z_v#0"], first["kepler.z_v#0"])
    assert list(by_seed(second)) == ["bright", "other.z", "other.z_state", "other.z_v"]


def test_a_kepler_feature_brings_its_shuffled_copy_and_the_pixel_floor():
    from lerobot_kepler.evaluation.extractors import with_controls

    assert with_controls("kepler:runs/a,ptvit") == "kepler:runs/a,ptvit,shuffled:runs/a,pixels"
    assert with_controls("kepler:runs/a,shuffled:runs/b,pixels") == "kepler:runs/a,shuffled:runs/b,pixels"  # given: kept
    assert with_controls("ptvit,pca64") == "ptvit,pca64"  # no encoder, no control
    assert with_controls("spec=kepler:runs/a") == "spec=kepler:runs/a"  # a named role is some experiment's arm
    assert with_controls("kepler:runs/a,pixels=ptvit") == "kepler:runs/a,pixels=ptvit,shuffled:runs/a"  # name taken


def test_the_same_weights_at_another_backbone_precision_never_share_a_cache_file(seed_dirs, tmp_path):
    import json
    import shutil

    int8 = tmp_path / "int8"
    shutil.copytree(seed_dirs / "seed0", int8)
    config = json.loads((int8 / "config.json").read_text())
    (int8 / "config.json").write_text(json.dumps({**config, "backbone_precision": "int8"}))
    auto = KeplerLatents(seed_dirs / "seed0")  # "auto": bf16 or fp32, as this CPU allows
    assert auto.cache_key != KeplerLatents(int8).cache_key  # same model.safetensors, other tokens
    assert auto.cache_key == KeplerLatents(seed_dirs / "seed0").cache_key  # and stable otherwise


def test_a_pca_as_wide_as_the_backbone_is_refused_before_anything_is_extracted():
    from lerobot_kepler.evaluation.extractors.pca import pca_feature

    with pytest.raises(ValueError, match=r"feature 'pca192'.*rotation, not a compression.*pca64"):
        parse_features("ptvit,pca192", backbone="vit_tiny_patch16_224")  # ViT-Tiny tokens are 192-d
    _, derived = parse_features("ptvit,pca64,small=pca8", backbone="vit_tiny_patch16_224")
    assert derived == [("pca64", "pca64"), ("small", "pca8")]
    data = np.random.default_rng(0).normal(size=(20, 6))
    with pytest.raises(ValueError, match="6-d PT-ViT"):
        pca_feature([data], [np.ones(20, bool)], 6)
