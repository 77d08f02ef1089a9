import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import timm
import torch
from safetensors.torch import load_file, save_file

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
from lerobot_kepler.spec.latents import Z_V

from ... import tolerances as tol


@pytest.fixture(scope="module")
def saved(tmp_path_factory, tiny_encoder):
    folder = tmp_path_factory.mktemp("encoder")
    tiny_encoder.save_pretrained(folder)
    return folder


def test_checkpoint_files(saved):
    assert {p.name for p in saved.iterdir()} == {"config.json", "model.safetensors", "README.md"}
    config = json.loads((saved / "config.json").read_text())
    assert config["model_type"] == "kepler_encoder" and config["config_version"] == 1 and config["vision_dim"] == 192
    assert any(k.startswith("backbone.") for k in load_file(str(saved / "model.safetensors")))  # self-contained
    assert "from_pretrained" in (saved / "README.md").read_text()


def test_round_trip_gives_identical_outputs(saved, tiny_encoder, random_packet):
    reloaded = KeplerEncoder.from_pretrained(saved)
    images = torch.randint(0, 256, (5, 3, 90, 120), dtype=torch.uint8)
    assert torch.equal(reloaded.encode_images(images), tiny_encoder.encode_images(images))
    packet = random_packet()
    for name, value in tiny_encoder.latents(packet).items():
        assert torch.equal(reloaded.latents(packet)[name], value), name


def test_encode_images_takes_any_batch_and_dtype(tiny_encoder):
    images = torch.randint(0, 256, (7, 3, 60, 80), dtype=torch.uint8)
    z_v = tiny_encoder.encode_images(images)
    assert z_v.shape == (7, 64) and torch.isfinite(z_v).all()
    torch.testing.assert_close(tiny_encoder.encode_images(images.float() / 255), z_v)
    torch.testing.assert_close(tiny_encoder.encode_images(images[:1])[0], z_v[0], rtol=0,  # a batch of 1 against 7
                               atol=tol.encoder_outputs(z_v.abs().max(), tiny_encoder))


def test_z_v_ignores_state_but_z_does_not(tiny_encoder, random_packet):
    packet = random_packet()
    images = torch.rand(packet["motor"].shape[0], 3, 64, 64)
    with_images = {k: v for k, v in packet.items() if k != "vision_tokens"} | {"rgb": images}
    assert torch.equal(tiny_encoder.encode(with_images, hide=("m", "e")), tiny_encoder.encode_images(images))
    z, z_v = tiny_encoder.encode(with_images), tiny_encoder.encode_images(images)  # the same tokens under other masks
    assert (z - z_v).abs().max() > tol.encoder_outputs(z_v.abs().max(), tiny_encoder, images=False)


def _copy(saved, tmp_path):
    for p in saved.iterdir():
        (tmp_path / p.name).write_bytes(p.read_bytes())
    return tmp_path


def test_missing_key_is_reported(saved, tmp_path):
    folder = _copy(saved, tmp_path)
    state = load_file(str(folder / "model.safetensors"))
    del state["fuser.queries"]
    save_file(state, str(folder / "model.safetensors"))
    with pytest.raises(ValueError, match=r"model\.safetensors.*missing keys \['fuser\.queries'\]"):
        KeplerEncoder.from_pretrained(folder)


def test_unexpected_key_and_wrong_shape_are_reported(saved, tmp_path):
    folder = _copy(saved, tmp_path)
    state = load_file(str(folder / "model.safetensors"))
    state["fuser.extra"] = torch.zeros(1)
    state["fuser.queries"] = torch.zeros(3, 64)
    save_file(state, str(folder / "model.safetensors"))
    with pytest.raises(ValueError, match=r"unexpected keys \['fuser\.extra'\].*wrong shapes fuser\.queries"):
        KeplerEncoder.from_pretrained(folder)


def test_unknown_config_version_and_field_are_reported(saved, tmp_path):
    folder = _copy(saved, tmp_path)
    config = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps(config | {"config_version": 99}))
    with pytest.raises(ValueError, match="config.json: unknown config_version 99"):
        KeplerEncoder.from_pretrained(folder)
    (folder / "config.json").write_text(json.dumps(config | {"num_experts": 4}))
    with pytest.raises(ValueError, match=r"unknown config fields \['num_experts'\]"):
        KeplerEncoder.from_pretrained(folder)


def test_missing_folder_is_reported(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such encoder folder"):
        KeplerEncoder.from_pretrained(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no model.safetensors"):
        (tmp_path / "config.json").write_text("{}")
        KeplerEncoder.from_pretrained(tmp_path)


def test_checkpoint_without_backbone_reloads_it_from_backbone_weights(tmp_path):
    config = KeplerEncoderConfig.tiny()
    donor = timm.create_model(config.backbone, pretrained=False, num_classes=0, **config.backbone_kwargs)
    weights = tmp_path / "vit.safetensors"
    save_file({k: v.contiguous() for k, v in donor.state_dict().items()}, str(weights))
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny(backbone_weights=str(weights)))
    encoder.save_pretrained(tmp_path / "slim", include_backbone=False)
    assert not any(k.startswith("backbone.") for k in load_file(str(tmp_path / "slim" / "model.safetensors")))
    images = torch.rand(2, 3, 224, 224)
    assert torch.equal(KeplerEncoder.from_pretrained(tmp_path / "slim").encode_images(images), encoder.encode_images(images))
    with pytest.raises(ValueError, match="random backbone must travel"):
        KeplerEncoder(KeplerEncoderConfig.tiny()).save_pretrained(tmp_path / "x", include_backbone=False)


def test_encode_tokens_are_the_queries_that_z_v_pools(tiny_encoder):
    images = torch.randint(0, 256, (3, 3, 64, 96), dtype=torch.uint8)
    tokens = tiny_encoder.encode_tokens(images)
    cfg = tiny_encoder.config
    assert tokens.shape == (3, cfg.num_queries, cfg.dim)
    assert torch.equal(tokens.mean(1), tiny_encoder.encode_images(images))  # eq. (7): z_v is their mean, same kernels
    assert tiny_encoder.encode_tokens(images[:0]).shape == (0, cfg.num_queries, cfg.dim)


def test_encode_tokens_pools_the_patch_grid_and_refuses_a_grid_finer_than_the_patches(tiny_encoder):
    images = torch.randint(0, 256, (2, 3, 64, 96), dtype=torch.uint8)
    tokens, grid = tiny_encoder.encode_tokens(images, patch_grid=2)
    patches = tiny_encoder.backbone(images)  # [B, rows*cols, D_v] on the backbone's grid (it resizes every frame)
    rows, cols = tiny_encoder.backbone.vit.patch_embed.grid_size
    quadrant = patches.view(2, rows, cols, -1)[:, : rows // 2, : cols // 2].mean(dim=(1, 2))  # top-left cell
    assert grid.shape == (2, 4, tiny_encoder.config.vision_dim)
    torch.testing.assert_close(grid[:, 0], quadrant, rtol=0, atol=tol.summed(rows * cols // 4, patches.abs().max(), torch.float32))
    assert torch.equal(tokens, tiny_encoder.encode_tokens(images))
    with pytest.raises(ValueError, match=f"patch_grid={rows + 1}"):
        tiny_encoder.encode_tokens(images, patch_grid=rows + 1)


# ---- the scene modality ----------------------------------------------------------------------------------

PRE_SCENE = Path(__file__).parent / "data" / "pre_scene_encoder"


def test_an_encoder_saved_before_the_scene_existed_loads_and_gives_its_z_v():
    """data/pre_scene_encoder: a small encoder saved by the code before the scene modality (commit d3f4402),
    with the z_v and tokens it gave for the stored images."""
    encoder = KeplerEncoder.from_pretrained(PRE_SCENE)
    assert encoder.config.scene_dim == 0 and encoder.fuser.modalities == ("v", "m", "e")
    expected = np.load(PRE_SCENE / "expected.npz")
    images = torch.from_numpy(expected["images"])
    z_v, tokens = encoder.encode_images(images), encoder.encode_tokens(images)
    bound = tol.encoder_outputs(float(np.abs(expected["z_v"]).max()), encoder)  # another CPU's kernels may round otherwise
    torch.testing.assert_close(z_v, torch.from_numpy(expected["z_v"]), rtol=0, atol=bound)
    torch.testing.assert_close(tokens, torch.from_numpy(expected["tokens"]), rtol=0, atol=bound)


def test_z_v_ignores_the_scene_exactly_and_z_reads_it(random_packet):
    torch.manual_seed(0)
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny(backbone_kwargs={"depth": 1}, scene_dim=6)).eval()
    images = torch.randint(0, 256, (4, 3, 64, 64), dtype=torch.uint8)
    state = {k: v for k, v in random_packet().items() if k != "vision_tokens"}
    scenes = [torch.randn(4, 6, generator=torch.Generator().manual_seed(s)) for s in (1, 2)]
    packets = [{**state, "rgb": images, "scene": s, "scene_mask": torch.ones(4, 6, dtype=torch.bool)} for s in scenes]
    z_v = encoder.encode_images(images)
    for packet in packets:
        assert torch.equal(encoder.encode(packet, hide=Z_V), z_v)  # the exported latent: the scene never enters
        assert torch.equal(encoder.latents(packet)["z_v"], encoder.latents(packets[0])["z_v"])
    z = [encoder.encode(p) for p in packets]
    assert (z[0] - z[1]).abs().max() > tol.encoder_outputs(z_v.abs().max(), encoder)
    reloaded = KeplerEncoder.from_pretrained(encoder.save_pretrained(Path(tempfile.mkdtemp())))
    assert reloaded.config.scene_dim == 6 and torch.equal(reloaded.encode(packets[0]), z[0])
