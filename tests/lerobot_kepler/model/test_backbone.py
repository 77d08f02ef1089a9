from pathlib import Path

import copy
import os
import subprocess
import sys

import pytest
import timm
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import nn

from lerobot_kepler import KeplerEncoderConfig
from lerobot_kepler.model import backbone as backbone_module
from lerobot_kepler.model.backbone import Bf16Linear, FrozenViTBackbone, Int8Linear, native_bf16, resolve_backbone_precision, resolve_precision
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.data.frames import iter_frames


@pytest.fixture(scope="module")
def backbone():
    return FrozenViTBackbone(KeplerEncoderConfig.tiny())


def test_patch_tokens_drop_prefix_and_follow_final_norm(backbone):
    images = torch.rand(2, 3, 224, 224)
    tokens = backbone(images)
    assert tokens.shape == (2, 196, 192)
    full = backbone.vit.forward_features(backbone.preprocess(images))
    assert tokens.dtype == torch.float32 and torch.equal(tokens, full[:, 1:].float())


def test_any_size_and_uint8_or_float(backbone):
    uint8 = torch.randint(0, 256, (3, 3, 96, 128), dtype=torch.uint8)
    from_uint8 = backbone(uint8)
    from_float = backbone(uint8.float() / 255)
    from_channels_last = backbone(uint8.permute(0, 2, 3, 1))
    assert from_uint8.shape == (3, 196, 192)
    torch.testing.assert_close(from_uint8, from_float)
    torch.testing.assert_close(from_uint8, from_channels_last)


def test_stays_frozen_in_train_mode(backbone):
    backbone.train()
    assert not backbone.training and not backbone.vit.training
    assert not any(p.requires_grad for p in backbone.parameters())
    images = torch.rand(1, 3, 64, 64, requires_grad=True)
    assert not backbone(images).requires_grad


def test_random_backbone_is_reproducible_from_its_seed():
    a, b = FrozenViTBackbone(KeplerEncoderConfig.tiny()), FrozenViTBackbone(KeplerEncoderConfig.tiny())
    c = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_seed=1))
    assert a.weights_hash() == b.weights_hash() != c.weights_hash()


def test_loads_local_safetensors_and_rejects_a_mismatch(tmp_path):
    config = KeplerEncoderConfig.tiny()
    donor = timm.create_model(config.backbone, pretrained=False, num_classes=0, **config.backbone_kwargs)
    path = tmp_path / "vit.safetensors"
    save_file({k: v.contiguous() for k, v in donor.state_dict().items()}, str(path))
    loaded = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_weights=str(path), backbone_seed=7, backbone_precision="fp32"))
    assert torch.equal(loaded.vit.pos_embed, donor.pos_embed)
    (tmp_path / "model.safetensors").write_bytes(path.read_bytes())
    from_folder = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_weights=str(tmp_path), backbone_seed=7, backbone_precision="fp32"))
    assert from_folder.weights_hash() == loaded.weights_hash()
    wrong = KeplerEncoderConfig.tiny(backbone_weights=str(path), backbone_kwargs={"depth": 3})
    with pytest.raises(ValueError, match=r"vit.safetensors: backbone weights do not fit.*missing \['blocks\.2\."):
        FrozenViTBackbone(wrong)
    with pytest.raises(FileNotFoundError, match="absent.safetensors: no such backbone weights"):
        FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_weights=str(tmp_path / "absent.safetensors")))


def test_auto_precision_is_bf16_exactly_where_bf16_matmul_is_native():
    cpuinfo = Path("/proc/cpuinfo")
    if not torch.cuda.is_available() and cpuinfo.is_file():  # an independent reading of the CPU flags
        flags = set(cpuinfo.read_text().split())
        avx512 = torch.backends.cpu.get_cpu_capability() == "AVX512"  # ATEN_CPU_CAPABILITY may hold kernels lower
        assert native_bf16() == (avx512 and bool({"amx_bf16", "avx512_bf16"} & flags))
    assert resolve_precision("auto") == ("bf16" if native_bf16() else "fp32")
    assert FrozenViTBackbone(KeplerEncoderConfig.tiny()).precision == resolve_precision("auto")
    with pytest.raises(ValueError, match="backbone_precision must be"):
        resolve_precision("fp16")


def test_a_process_held_to_avx2_kernels_gets_fp32_and_7_bit_int8_activations():
    """ATEN_CPU_CAPABILITY=avx2 runs an AVX2 machine's kernels on any x86 CPU: no bf16 there (oneDNN's packed
    bf16 linear needs AVX-512), and int8 must keep activations to 7 bits (AVX2's saturating int16 sums)."""
    code = ("from lerobot_kepler.model import backbone as b; import torch; "
            "print(torch.backends.cpu.get_cpu_capability(), b.native_bf16(), b.resolve_precision('auto'), b.REDUCE_RANGE)")
    env = {**os.environ, "ATEN_CPU_CAPABILITY": "avx2"}
    got = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.split()
    if got[0] != "AVX2":
        pytest.skip(f"this CPU's kernels cannot be held to AVX2 (capability {got[0]})")
    assert got[1:] == ["False", "fp32", "True"]


# bf16-only code paths run where bf16 is native; elsewhere the request must fail early and clearly.
needs_native_bf16 = pytest.mark.skipif(not native_bf16(), reason="bf16 is not native here: "
                                       "test_bf16_where_it_is_not_native_is_refused_before_any_weights_load covers this CPU")


def test_bf16_where_it_is_not_native_is_refused_before_any_weights_load(monkeypatch, tmp_path):
    if native_bf16():  # on a bf16-native machine, ask as an AVX2-only CPU would answer
        monkeypatch.setattr(backbone_module, "native_bf16", lambda: False)
    absent = str(tmp_path / "absent.safetensors")  # a weights error would name this file: it must not be reached
    with pytest.raises(ValueError, match=r"^precision 'bf16' is not native on this machine \(.+\): needs "
                       r".*; use 'auto', which picks fp32 here, or 'fp32'$"):
        FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="bf16", backbone_weights=absent))
    assert FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="auto")).precision == "fp32"


@needs_native_bf16
def test_bf16_multiplies_in_bf16_keeps_the_residual_stream_fp32_and_returns_fp32():
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="bf16"))
    vit = backbone.vit
    assert vit.blocks[0].attn.qkv.weight.dtype == vit.blocks[0].mlp.fc1.weight.dtype == torch.bfloat16
    assert vit.pos_embed.dtype == vit.norm.weight.dtype == torch.float32
    assert all(block.attn.fused_attn for block in vit.blocks)  # timm's SDPA path
    assert isinstance(vit.blocks[0].mlp.act, nn.Identity) and vit.blocks[0].mlp.fc1.gelu  # GELU fused into fc1
    fp32 = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="fp32")).vit
    assert vit.state_dict().keys() == fp32.state_dict().keys()  # checkpoints load into either precision
    assert backbone(torch.rand(2, 3, 64, 64)).dtype == torch.float32


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a.float() - b).norm() / b.norm()).item()


@needs_native_bf16
@torch.no_grad()
def test_bf16_linear_matches_fp32_and_follows_new_weights_and_copies():
    torch.manual_seed(0)
    x = torch.randn(2, 7, 64)
    linear, other = nn.Linear(64, 96), nn.Linear(64, 96)
    fused = Bf16Linear(linear, gelu=True)
    assert fused(x).dtype == torch.bfloat16 and _rel(fused(x), F.gelu(linear(x))) < 1e-2
    fused.load_state_dict(other.state_dict())  # same keys as nn.Linear; the packed weight must not go stale
    assert _rel(fused(x), F.gelu(other(x))) < 1e-2 and _rel(fused(x), F.gelu(linear(x))) > 0.5
    assert _rel(copy.deepcopy(fused)(x), F.gelu(other(x))) < 1e-2  # EMA targets deep-copy encoders
    assert _rel(Bf16Linear(other)(x), other(x)) < 1e-2


@needs_native_bf16
def test_bf16_tokens_are_within_one_percent_of_fp32_on_real_frames(converted_root):
    """ViT-B/16 (the default backbone), frames decoded from a converted dataset."""
    root = converted_root / "rh20t_cfg1"
    data = load_dataset(root)
    _, frames = next(iter_frames(root, data.video_keys[0], data.episode_index, data.columns["timestamp"],
                                 batch_size=32, fps=data.fps))
    images = torch.from_numpy(frames[[0, len(frames) // 2]])
    fp32, bf16 = (FrozenViTBackbone(KeplerEncoderConfig(backbone_precision=p))(images) for p in ("fp32", "bf16"))
    error = (torch.linalg.matrix_norm(bf16 - fp32) / torch.linalg.matrix_norm(fp32)).max().item()
    assert 0 < error < 0.01  # relative Frobenius error per image; > 0: bf16 really ran


@torch.no_grad()
def test_int8_linear_matches_fp32_within_its_quantisation_error_and_follows_new_weights():
    torch.manual_seed(0)
    x = torch.randn(2, 7, 64)
    linear, other = nn.Linear(64, 96), nn.Linear(64, 96)
    int8 = Int8Linear(linear)
    assert int8.weight.dtype == torch.float32 and int8.state_dict().keys() == linear.state_dict().keys()
    assert 0 < _rel(int8(x), linear(x)) < 0.03  # > 0: the int8 kernel really ran
    int8.load_state_dict(other.state_dict())  # the packed copy must not go stale
    assert _rel(int8(x), other(x)) < 0.03 and _rel(int8(x), linear(x)) > 0.5
    assert _rel(copy.deepcopy(int8)(x), other(x)) < 0.03  # EMA targets deep-copy encoders


def test_int8_backbone_quantises_every_block_linear_keeps_fp32_checkpoints_and_hashes_apart():
    int8 = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="int8"))
    fp32 = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="fp32"))
    linears = [m for m in int8.vit.blocks.modules() if isinstance(m, nn.Linear)]
    assert linears and all(isinstance(m, Int8Linear) for m in linears)
    assert int8.vit.state_dict().keys() == fp32.vit.state_dict().keys()
    assert all(torch.equal(a, b) for a, b in zip(int8.vit.state_dict().values(), fp32.vit.state_dict().values()))
    assert int8.weights_hash() != fp32.weights_hash()  # a feature cache never mixes their tokens
    images = torch.rand(2, 3, 64, 64)
    assert int8(images).dtype == torch.float32
    error = (torch.linalg.matrix_norm(int8(images) - fp32(images)) / torch.linalg.matrix_norm(fp32(images))).max().item()
    assert 0 < error < 0.05
    assert resolve_backbone_precision("auto") == resolve_precision("auto")  # auto never picks int8
    with pytest.raises(ValueError, match="'auto', 'bf16', 'fp32' or 'int8'"):
        resolve_backbone_precision("int4")


@torch.no_grad()
def test_auto_tokens_of_a_frame_do_not_depend_on_its_batch_mates_and_int8_ones_do():
    """Why "auto" never picks int8: a policy's frames arrive one at a time in closed loop but were cached
    32 at a time. Auto's tokens (bf16 or fp32) of a frame are the same alone and in a batch with a bright
    outlier frame; int8's move, since its activations share one dynamic scale per batch."""
    images = torch.randint(60, 180, (4, 3, 64, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    images[3] = 255  # a blown-out frame widens the batch's activation range
    # measured: auto 0 (bit-identical) here; int8 0.9% (AVX-512 VNNI, 8-bit activations), 1.8% (AVX2, 7-bit)
    for precision, apart in (("auto", lambda change: change < 1e-5), ("int8", lambda change: change > 3e-3)):
        model = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision=precision))
        together, alone = model(images), torch.cat([model(frame[None]) for frame in images])
        change = (torch.linalg.matrix_norm(together - alone) / torch.linalg.matrix_norm(alone))[:3].max().item()
        assert apart(change), (precision, model.precision, change)
