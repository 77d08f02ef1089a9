"""What was silently accepted and is now refused: duplicate feature names, a robots file redefining a
built-in robot, an fps that disagrees with the data, images smaller than a patch, outputs inside inputs."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch

from lerobot_kepler.spec import robots
from lerobot_kepler.spec.images import as_image_batch

PROBE = "lerobot_kepler.evaluation.cli"
CACHE = "lerobot_kepler.training.cache.cli"
UR5_DOF7 = {"ur5": {"robot_id": 1, "dof": 7, "joint_velocity": False, "force_sensor": True}}


@pytest.mark.parametrize("features, name", [("pixels pixels", "'pixels'"), ("a=ptvit a=pixels", "'a'"),
                                            ("pixels:24 pixels:32", "'pixels'"), ("ptvit pca64 ptvit", "'ptvit'")])
def test_duplicate_feature_names_are_refused_before_loading(main_of, converted_copy, tmp_path, refused, tree, features, name):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    before = tree(data)
    proc = main_of(PROBE)("--dataset", data, "--features", *features.split(), "--out", tmp_path / "probe")
    refused(proc, "kepler-probe", "--features", name, "given twice", "NAME=")
    assert not (tmp_path / "probe").exists() and tree(data) == before


def test_distinct_names_for_the_same_kind_are_accepted():
    from lerobot_kepler.evaluation.extractors import feature_entries

    assert [e[1] or e[2] for e in feature_entries("pixels,small=pixels:8,kepler_shuffled=shuffled:D")] == \
        ["pixels", "small", "kepler_shuffled"]


@pytest.fixture
def registry(monkeypatch):
    """The robot registry as loaded, restored after the test (it is process-global)."""
    robots.known_robots()
    monkeypatch.setattr(robots, "_REGISTRY", dict(robots._REGISTRY))
    return robots


def test_a_robots_file_that_changes_a_built_in_robot_is_refused(registry, tmp_path):
    path = tmp_path / "robots.json"
    path.write_text(json.dumps(UR5_DOF7))
    with pytest.raises(ValueError, match=r"redefines built-in robot 'ur5' \(dof 6 -> 7.*_override_builtin") as err:
        registry.register_robots_file(path)
    assert str(path) in str(err.value)
    assert registry.get_robot("ur5").dof == 6


def test_the_same_values_again_are_accepted_silently(registry, tmp_path, caplog):
    path = tmp_path / "robots.json"
    path.write_text(json.dumps({"ur5": {"robot_id": 1, "dof": 6, "joint_velocity": False, "force_sensor": True,
                                        "joint_limits_rad": [[-6.2832, 6.2832]] * 6, "gripper_stroke_m": 0.11}}))
    with caplog.at_level(logging.WARNING):
        registry.register_robots_file(path)
    assert registry.get_robot("ur5") == registry._BUILTIN["ur5"] and not caplog.records


def test_an_explicit_override_is_allowed_and_loud(registry, tmp_path, caplog):
    path = tmp_path / "robots.json"
    path.write_text(json.dumps({"_override_builtin": ["ur5"], **UR5_DOF7}))
    with caplog.at_level(logging.WARNING):
        registry.register_robots_file(path)
    assert registry.get_robot("ur5").dof == 7
    warning = " ".join(r.getMessage() for r in caplog.records)
    assert "WARNING" in warning and "overrides built-in robot 'ur5'" in warning and "dof 6 -> 7" in warning and str(path) in warning


def test_an_override_of_a_robot_that_is_not_built_in_is_refused(registry, tmp_path):
    path = tmp_path / "robots.json"
    path.write_text(json.dumps({"_override_builtin": ["ur6"], **UR5_DOF7}))
    with pytest.raises(ValueError, match="ur6"):
        registry.register_robots_file(path)


def test_kepler_robots_redefining_ur5_stops_the_cli(cli, converted_copy, tmp_path, refused):
    path = tmp_path / "robots.json"
    path.write_text(json.dumps(UR5_DOF7))
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = cli(CACHE, "--dataset", data, "--cache", tmp_path / "cache", "--tiny", env={"KEPLER_ROBOTS": str(path)})
    refused(proc, "kepler-cache", path, "'ur5'", "dof 6 -> 7")
    assert not (tmp_path / "cache" / "rh20t_cfg3").exists()


def test_an_info_fps_that_disagrees_with_the_data_names_both_values(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    info_path = data / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    real = info["fps"]
    info_path.write_text(json.dumps({**info, "fps": real + 5}))
    proc = main_of(CACHE)("--dataset", data, "--cache", tmp_path / "cache", "--tiny")
    line = refused(proc, "kepler-cache", info_path, f"fps {real + 5}", f"{real:g} fps")
    assert "timestamps" in line or ".mp4" in line


def test_a_video_at_another_rate_than_info_is_named(converted_copy, tmp_path):
    import av

    from lerobot_kepler.data.datasets import check_fps

    data = converted_copy(tmp_path) / "rh20t_cfg3"
    info = json.loads((data / "meta" / "info.json").read_text())
    key = next(k for k, spec in info["features"].items() if spec["dtype"] == "video")
    video = sorted((data / "videos" / key).glob("**/*.mp4"))[0]
    with av.open(str(video)) as source:
        rate = float(source.streams.video[0].average_rate)
    check_fps(data, rate, {}, [key])  # agreeing: no error
    check_fps(data, rate * 1.01, {}, [key])  # within the tolerance (29.97 vs 30 is fine)
    with pytest.raises(ValueError, match=rf"fps {rate * 2:g} disagrees with {video}.* {rate:.4g} fps"):
        check_fps(data, rate * 2, {}, [key])


def test_images_smaller_than_one_patch_are_refused():
    with pytest.raises(ValueError, match=r"1x1 px .* smaller than one 8x8 patch"):
        as_image_batch(torch.zeros(1, 3, 1, 1, dtype=torch.uint8), patch=8)
    with pytest.raises(ValueError, match=r"7x3 px"):
        as_image_batch(np.zeros((2, 3, 7, 3), np.uint8), patch=8)  # reads both ways: channel-first, so H 7 x W 3
    assert as_image_batch(torch.zeros(1, 3, 8, 8, dtype=torch.uint8), patch=8).shape == (1, 3, 8, 8)
    assert as_image_batch(torch.zeros(0, 3, 1, 1, dtype=torch.uint8), patch=8).shape == (0, 3, 1, 1)  # empty: nothing to see


@pytest.mark.parametrize("shape", [(2, 3, 3, 3), (2, 3, 5, 3), (3, 4, 3)])
def test_a_shape_that_reads_both_ways_is_read_channel_first(shape):
    pixels = torch.arange(int(np.prod(shape)), dtype=torch.float32).reshape(shape) / np.prod(shape)
    batch = as_image_batch(pixels)
    torch.testing.assert_close(batch, pixels if len(shape) == 4 else pixels[None])  # never permuted
    from lerobot_kepler.spec import images

    assert "is read channel-first" in " ".join(images.__doc__.split())  # the rule is documented where the contract lives


@pytest.mark.parametrize("module, prog, args, flag", [
    ("lerobot_kepler.training.cli", "kepler-train", ["--dataset", "{data}", "--out", "{data}", "--tiny"], "--out"),
    ("lerobot_kepler.training.cli", "kepler-train", ["--dataset", "{data}", "--out", "{data}/runs/a", "--tiny"], "--out"),
    ("lerobot_kepler.training.cli", "kepler-train", ["--dataset", "{data}", "--out", "{tmp}/run", "--cache", "{data}/c", "--tiny"], "--cache"),
    (CACHE, "kepler-cache", ["--dataset", "{data}", "--cache", "{data}/meta/cache", "--tiny"], "--cache"),
    (PROBE, "kepler-probe", ["--dataset", "{data}", "--features", "pixels", "--out", "{data}/probe"], "--out"),
    ("lerobot_kepler.pretraining.cli", "kepler-pretrain-backbone", ["--dataset", "{data}", "--out", "{data}/vit", "--tiny"], "--out"),
    ("lerobot_kepler.diagnostics.cli", "kepler-diagnose", ["--encoder", "{encoder}", "--dataset", "{data}", "--out", "{data}/diag"], "--out"),
])
def test_an_output_inside_an_input_is_refused(main_of, converted_copy, tiny_encoder, tmp_path, refused, tree, module, prog, args, flag):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    before = tree(data)
    fill = {"data": data, "tmp": tmp_path, "encoder": tiny_encoder}
    proc = main_of(module)(*[a.format(**fill) for a in args])
    refused(proc, prog, flag, "inside", str(data))
    assert tree(data) == before


def test_the_converters_out_inside_its_src_is_refused(main_of, rh20t_root, tmp_path, refused, tree):
    # A one-configuration source of symlinked scenes, so the refused --out can live inside it.
    src = tmp_path / "src"
    (src / "RH20T_cfg3").mkdir(parents=True)
    for scene in sorted((rh20t_root / "RH20T_cfg3").iterdir())[:1]:
        (src / "RH20T_cfg3" / scene.name).symlink_to(scene)
    proc = main_of("converters.rh20t.__main__")("--src", src, "--out", src / "converted")
    refused(proc, "kepler-convert-rh20t", "--out", "inside --src", str(src))
    assert not (src / "converted").exists()


def test_the_encoder_refuses_an_image_smaller_than_its_patch():
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.model.modeling_kepler import KeplerEncoder

    encoder = KeplerEncoder(KeplerEncoderConfig.tiny()).eval()
    with pytest.raises(ValueError, match="smaller than one"):
        encoder.encode_images(torch.zeros(1, 3, 1, 1, dtype=torch.uint8))
