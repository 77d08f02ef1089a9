"""Feature cache on converted data: tokens = backbone(decoded frame), packet fields, identity, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_kepler.spec import features as kf
from lerobot_kepler.model.backbone import FrozenViTBackbone, native_bf16
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.spec.packet import build_packet
from lerobot_kepler.spec.robots import get_robot
from lerobot_kepler.training.cache import bytes_per_frame, cache_features, open_dataset, read_manifest

from ... import tolerances as tol


def test_cache_records_backbone_and_every_dataset(tiny_cache, converted_root):
    manifest = read_manifest(tiny_cache)
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny())
    assert manifest["backbone"]["weights_hash"] == backbone.weights_hash()
    assert manifest["token_shape"] == [196, 192] and manifest["token_dtype"] == "float16"
    assert sorted(manifest["datasets"]) == [f"rh20t_cfg{i}" for i in range(1, 8)]
    assert all(d["complete"] for d in manifest["datasets"].values())
    assert 196 * 192 * 2 < bytes_per_frame(tiny_cache) < 196 * 192 * 2 + 4096


def test_tokens_and_packet_fields_match_the_dataset_frames(tiny_cache, converted_root):
    name = "rh20t_cfg3"
    fields, tokens = open_dataset(tiny_cache, name)
    ds = LeRobotDataset(f"local/{name}", root=converted_root / name, video_backend="pyav")
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny())
    rows = [0, len(ds) // 2, len(ds) - 1]
    frames = [ds[i] for i in rows]
    images = torch.stack([f[kf.IMAGE] for f in frames])  # float [0, 1] from LeRobot's own decoder
    expected = backbone((images * 255).round().to(torch.uint8)).numpy()
    # the same frames through the backbone in the cache's batches and here in one of 3, then stored as fp16
    scale = np.abs(expected).max()
    bound = tol.backbone_outputs(scale, backbone) + tol.rounded(scale, np.float16)
    np.testing.assert_allclose(tokens[0][rows].astype(np.float32), expected, rtol=0, atol=bound)
    robot = get_robot(read_manifest(tiny_cache)["datasets"][name]["robot_type"])
    for i, frame in zip(rows, frames):
        state = {k: v.numpy() for k, v in frame.items() if k.startswith("observation.") and k != kf.IMAGE}
        packet = build_packet(state, robot)
        for key in ("motor_mask", "ee_mask", "robot_id", "ts"):
            np.testing.assert_array_equal(fields[key][i], packet[key], err_msg=key)
        for key in ("motor", "ee"):  # float32 sin, cos, log1p and 6-D rotations of all rows here, of one row there
            scale = np.abs(packet[key]).max()
            bound = tol.elementary(scale, np.float32, calls=2) + tol.rotation(np.float32, scale)
            np.testing.assert_allclose(fields[key][i], packet[key], rtol=0, atol=bound, err_msg=key)
        assert fields["episode_index"][i] == int(frame["episode_index"])


def test_another_backbone_is_refused(tiny_cache, converted_root):
    other = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_seed=1))
    with pytest.raises(ValueError, match="refusing"):
        cache_features([converted_root / "rh20t_cfg1"], tiny_cache, other, progress=False)


@pytest.mark.skipif(not native_bf16(), reason="bf16 is not native here (tests/lerobot_kepler/test_backbone.py checks its refusal)")
def test_fp32_and_bf16_tokens_of_the_same_weights_never_mix(converted_root, tmp_path):
    bf16, fp32 = (FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision=p)) for p in ("bf16", "fp32"))
    cache = cache_features([converted_root / "rh20t_cfg6"], tmp_path / "cache", bf16, progress=False)
    assert read_manifest(cache)["backbone"]["precision"] == "bf16"
    with pytest.raises(ValueError, match=r"precision bf16\), refusing to add tokens .* precision fp32"):
        cache_features([converted_root / "rh20t_cfg6"], cache, fp32, progress=False)


def test_resume_recomputes_only_rows_not_flagged_done(tiny_cache, converted_root, tmp_path):
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny())
    cache = cache_features([converted_root / "rh20t_cfg6"], tmp_path / "cache", backbone, progress=False)
    _, tokens = open_dataset(cache, "rh20t_cfg6")
    complete = np.array(tokens[0])
    # The state a kill leaves: manifest incomplete, some rows' tokens unwritten and not flagged done.
    manifest = read_manifest(cache)
    manifest["datasets"]["rh20t_cfg6"]["complete"] = False
    (cache / "manifest.json").write_text(json.dumps(manifest))
    done = np.load(cache / "rh20t_cfg6" / "done-00000.npy", mmap_mode="r+")
    shard = np.load(cache / "rh20t_cfg6" / "tokens-00000.npy", mmap_mode="r+")
    done[10:30] = False
    shard[10:30] = 0
    shard[0] = 7.0  # flagged done: must survive untouched
    done.flush()
    shard.flush()
    del done, shard, tokens
    cache_features([converted_root / "rh20t_cfg6"], cache, backbone, progress=False)
    _, tokens = open_dataset(cache, "rh20t_cfg6")
    assert np.array_equal(tokens[0][10:30], complete[10:30])
    assert (tokens[0][0] == 7.0).all()


def test_a_changed_split_file_is_reread_by_a_complete_cache_without_recomputing_tokens(converted_root, tmp_path):
    """Editing splits.csv after caching must not let training see rows the probe now holds out."""
    import shutil

    import pandas as pd

    from lerobot_kepler.data.datasets import load_dataset
    from lerobot_kepler.training.data import CachedRows

    data = tmp_path / "converted"
    shutil.copytree(converted_root / "rh20t_cfg6", data / "rh20t_cfg6")
    shutil.copy2(converted_root / "splits.csv", data / "splits.csv")
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny())
    cache = cache_features([data / "rh20t_cfg6"], tmp_path / "cache", backbone, progress=False)
    before = CachedRows(cache, ["rh20t_cfg6"]).fields["held_out"]
    tokens = sorted((cache / "rh20t_cfg6").glob("tokens-*.npy"))
    stamps = [p.stat().st_mtime_ns for p in tokens]
    splits = pd.read_csv(data / "splits.csv")
    cfg6 = splits["cfg"] == 6
    splits.loc[cfg6, "split"] = splits.loc[cfg6, "split"].map({"train": "test", "test": "train"})
    splits.to_csv(data / "splits.csv", index=False)
    cache_features([data / "rh20t_cfg6"], cache, backbone, progress=False)
    after = CachedRows(cache, ["rh20t_cfg6"]).fields["held_out"]
    np.testing.assert_array_equal(after, ~before)
    np.testing.assert_array_equal(after, load_dataset(data / "rh20t_cfg6").held_out)
    assert [p.stat().st_mtime_ns for p in tokens] == stamps  # the tokens were kept
