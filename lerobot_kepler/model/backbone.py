"""The frozen vision backbone: a timm ViT whose patch tokens feed the fuser (Section "Token representation").

Patch tokens are `forward_features(x)[:, num_prefix_tokens:]`, i.e. after the final norm with the class
and register tokens dropped, so N_v follows the backbone (196 for patch 16 at 224 px, 256 for patch 14).
Resizing and ImageNet normalisation happen inside, so callers pass raw frames. The backbone never
trains: parameters carry no grad and it stays in eval mode even when the outer module is put in train mode.

Weights (`lerobot_kepler.model.backbone_weights`) load through timm's own pretrained path, so timm's checkpoint
filters handle classifier heads, DINOv2 / I-JEPA / SigLIP layouts, register tokens and position-embedding
resampling. Precision (`KeplerEncoderConfig.backbone_precision`): "auto" runs weights and activations in bf16
where the hardware multiplies bf16 natively, else fp32; tokens leave the backbone as fp32 either way.
"""

from __future__ import annotations

import hashlib
import logging
import platform
import re
from contextlib import contextmanager
from pathlib import Path

import timm
import torch
import torch.nn.functional as F
from timm.models._registry import split_model_name_tag
from torch import nn

from lerobot_kepler.model.backbone_weights import create_pretrained, resolve_weights_file  # noqa: F401 (re-export)
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.spec.images import as_image_batch

logger = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PRECISIONS = {"bf16": torch.bfloat16, "fp32": torch.float32}


def avx512_kernels() -> bool:
    """Whether torch's CPU kernels run AVX-512 in this process: the CPU has it and ATEN_CPU_CAPABILITY does not
    hold the process lower (ATEN_CPU_CAPABILITY=avx2 runs an AVX2 machine's kernels, e.g. to measure them)."""
    return torch.backends.cpu.get_cpu_capability() == "AVX512"


def cpu_native_bf16() -> bool:
    """Whether this CPU multiplies bf16 matrices natively: AMX or AVX512-BF16, with AVX-512 kernels enabled."""
    return avx512_kernels() and bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def native_bf16() -> bool:
    """Whether this machine multiplies bf16 matrices natively: CUDA compute capability >= 8.0 when a GPU
    is present (where the model will run), else `cpu_native_bf16`."""
    if torch.cuda.is_available():
        return torch.cuda.get_device_capability() >= (8, 0)
    return cpu_native_bf16()


def _machine() -> str:
    """The device bf16 would run on, for error messages: the GPU's name, else the CPU model."""
    if torch.cuda.is_available():
        return torch.cuda.get_device_name()
    cpuinfo = Path("/proc/cpuinfo")
    models = re.findall(r"^model name\s*:\s*(.+)$", cpuinfo.read_text(), re.M) if cpuinfo.is_file() else []
    return f"CPU {models[0].strip() if models else platform.processor() or platform.machine()}"


# oneDNN first: its dynamic int8 linear ran a ViT-B/16 backbone at 1.56x timm fp32 against 1.52x for
# "x86" (fbgemm) with torch's kernels held to AVX2, and at 2.9-3.0x against 1.84x with AVX-512 VNNI + AMX
# (same token error; README Benchmarks says which run gave each).
INT8_ENGINES = ("onednn", "x86", "fbgemm")


def int8_engine() -> str | None:
    """torch's fastest quantized CPU engine for dynamic int8 linears in this build (`INT8_ENGINES`), or None."""
    engines = torch.backends.quantized.supported_engines
    return next((e for e in INT8_ENGINES if e in engines), None)


@contextmanager
def _quantized_engine(engine: str):
    """torch's quantized engine set to `engine` while the weight is packed: the packed object carries its
    engine's kernels from then on, so the process-wide setting is put back at once."""
    before = torch.backends.quantized.engine
    torch.backends.quantized.engine = engine
    try:
        yield
    finally:
        torch.backends.quantized.engine = before


def resolve_backbone_precision(precision: str) -> str:
    """The backbone's precision: `resolve_precision`'s rule, plus the opt-in "int8" (dynamic int8 linears,
    for CPUs without native bf16; README Benchmarks has its speed, token error and probe R^2).

    "auto" never picks int8, although its probe R^2 change is within the bootstrap SE: its activations share
    one scale per batch, so a frame's tokens move with its batch-mates (4.3% relative between a frame alone
    and in a batch of 8 under AVX2 kernels, more than int8's own 3.8% error against fp32). A policy trained
    on a cache made at batch 32 would see other inputs at batch 1 in closed loop. One scale per token
    removes that but left at most 1.24x timm fp32 under AVX2 kernels, against 1.56x (README Benchmarks)."""
    if precision == "int8":
        if int8_engine() is None:
            raise ValueError(f"backbone_precision 'int8' needs one of torch's quantized engines {INT8_ENGINES}, which this torch build "
                             f"lacks (engines: {torch.backends.quantized.supported_engines}); use 'auto' or 'fp32'")
        return "int8"
    if precision not in ("auto", *PRECISIONS):
        raise ValueError(f"backbone_precision must be 'auto', 'bf16', 'fp32' or 'int8', got {precision!r}")
    return resolve_precision(precision)


def resolve_precision(precision: str) -> str:
    """"auto" | "bf16" | "fp32" -> "bf16" or "fp32".

    An explicit "bf16" where it is not native is refused here, before any weights load: on a CPU with
    neither AMX nor AVX512-BF16 (e.g. AVX2-only) oneDNN's packed bf16 linear fails deep inside the first
    forward, and where it does run it is emulated and slower than fp32."""
    if precision == "auto":
        return "bf16" if native_bf16() else "fp32"
    if precision not in PRECISIONS:
        raise ValueError(f"backbone_precision must be 'auto', 'bf16' or 'fp32', got {precision!r}")
    if precision == "bf16" and not native_bf16():
        need = ("compute capability >= 8.0" if torch.cuda.is_available()
                else "the CPU flag amx_bf16 or avx512_bf16, with AVX-512 kernels (ATEN_CPU_CAPABILITY unset or avx512)")
        raise ValueError(f"precision 'bf16' is not native on this machine ({_machine()}): needs {need}; "
                         "use 'auto', which picks fp32 here, or 'fp32'")
    return precision


def _cast_inputs(module: nn.Module, args: tuple) -> tuple:
    dtype = next(module.parameters()).dtype
    return tuple(a.to(dtype) if torch.is_tensor(a) and a.is_floating_point() else a for a in args)


def _fp32_output(module: nn.Module, args: tuple, output):
    return output.float()


class Bf16Linear(nn.Linear):
    """A frozen nn.Linear held in bf16: fp32 or bf16 input [..., in] -> bf16 [..., out], optionally with the
    exact (erf) GELU after it. Same parameter names as the nn.Linear it replaces, so state dicts and the
    weights hash are unchanged.

    On CPU it multiplies through oneDNN with the weight reordered once into oneDNN's blocked (AMX) layout,
    bias and GELU fused as post-ops: the kernels torch.compile's CPU freezing path emits, without the
    compile. Against F.linear in bf16 this saves the per-call weight reorder and the separate bias copy and
    GELU passes (bench/encoder.py). The packed copy is rebuilt whenever the weight changes (load_state_dict,
    .to()). Elsewhere (CUDA, autograd, under torch.compile, which packs by itself) it is F.linear."""

    def __init__(self, linear: nn.Linear, gelu: bool = False):
        super().__init__(linear.in_features, linear.out_features, bias=linear.bias is not None, device="meta")
        self.weight = nn.Parameter(linear.weight.detach().to(torch.bfloat16), requires_grad=False)
        if linear.bias is not None:
            self.bias = nn.Parameter(linear.bias.detach().to(torch.bfloat16), requires_grad=False)
        self.gelu = gelu
        self._packed = (None, None)  # (weight version key, oneDNN-layout weight)

    def __getstate__(self) -> dict:
        """Copies and pickles leave the packed weight behind (an opaque oneDNN tensor has no storage to copy);
        the copy packs its own on first use."""
        return {**super().__getstate__(), "_packed": (None, None)}

    def _packed_weight(self) -> torch.Tensor:
        key = (self.weight.data_ptr(), self.weight._version)
        if self._packed[0] != key:
            self._packed = (key, torch.ops.mkldnn._reorder_linear_weight(self.weight.detach()))
        return self._packed[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(torch.bfloat16)
        eager_inference = not torch.compiler.is_compiling() and not (torch.is_grad_enabled() and x.requires_grad)
        if eager_inference and x.device.type == "cpu" and torch.backends.mkldnn.is_available():
            attr, algorithm = ("gelu", "none") if self.gelu else ("none", "")
            return torch.ops.mkldnn._linear_pointwise(x, self._packed_weight(), self.bias, attr, [], algorithm)
        out = F.linear(x, self.weight, self.bias)
        return F.gelu(out) if self.gelu else out


# Without AVX512-VNNI, x86 int8 kernels multiply-add u8 x s8 pairs into saturating int16 (vpmaddubsw): 8-bit
# activations overflow it (8.7% error on one linear, measured on an AVX2-only CPU model), 7-bit ones cannot.
# AVX2 kernels saturate even on a CPU with VNNI, so 8 bits only where AVX-512 kernels run.
REDUCE_RANGE = not (avx512_kernels() and torch.cpu._is_vnni_supported())


class Int8Linear(nn.Linear):
    """A frozen nn.Linear that multiplies in int8 on CPU: fp32 input [..., in] -> fp32 [..., out], with the
    weight quantized per output channel (symmetric, once, then kept packed for `int8_engine()`'s kernels)
    and the activations quantized per call at run time (dynamic quantization: one scale for the whole batch,
    so a frame's tokens depend on its batch-mates, see `resolve_backbone_precision`). Same parameter names and
    fp32 values as the nn.Linear it replaces, so state dicts load into it unchanged; the packed copy is
    rebuilt whenever the weight changes. Off the CPU, or with autograd, it is plain F.linear in fp32.

    Why: on CPUs without native bf16 (AVX2 only) an fp32 ViT already runs at the machine's fp32 GEMM
    peak; int8's VNNI / AVX2 vpmaddubsw kernels are the remaining lever."""

    def __init__(self, linear: nn.Linear):
        super().__init__(linear.in_features, linear.out_features, bias=linear.bias is not None, device="meta")
        self.weight = nn.Parameter(linear.weight.detach().float().clone(), requires_grad=False)
        if linear.bias is not None:
            self.bias = nn.Parameter(linear.bias.detach().float().clone(), requires_grad=False)
        self._packed = (None, None)  # (weight version key, packed int8 weight)

    def __getstate__(self) -> dict:
        return {**super().__getstate__(), "_packed": (None, None)}  # packed params do not deep-copy; repack on use

    def _packed_weight(self):
        key = (self.weight.data_ptr(), self.weight._version, None if self.bias is None else self.bias._version)
        if self._packed[0] != key:
            w = self.weight.detach()
            scale = (w.abs().amax(dim=1).clamp_min(1e-12) / 127).double()
            q = torch.quantize_per_channel(w, scale, torch.zeros_like(scale, dtype=torch.long), 0, torch.qint8)
            bias = None if self.bias is None else self.bias.detach()
            with _quantized_engine(int8_engine()):
                self._packed = (key, torch.ops.quantized.linear_prepack(q, bias))
        return self._packed[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        eager_inference = not torch.compiler.is_compiling() and not (torch.is_grad_enabled() and x.requires_grad)
        if eager_inference and x.device.type == "cpu":
            return torch.ops.quantized.linear_dynamic(x.float(), self._packed_weight(), REDUCE_RANGE)
        return F.linear(x.float(), self.weight, self.bias)


def _int8_compute(vit: nn.Module) -> None:
    """Every linear of the blocks (qkv, proj, fc1, fc2: ~97% of a ViT's FLOPs) as an `Int8Linear`; the patch
    embedding, the norms, attention's softmax(QK^T)V and the residual stream stay fp32."""
    for block in getattr(vit, "blocks", []):
        for parent in (getattr(block, "attn", None), getattr(block, "mlp", None)):
            for name, child in list(parent.named_children()) if parent is not None else []:
                if type(child) is nn.Linear:
                    setattr(parent, name, Int8Linear(child))


def _bf16_compute(vit: nn.Module) -> None:
    """bf16 weights and activations for the matmul-heavy parts (the patch embedding, every linear layer of
    the blocks, attention itself), fp32 for the residual stream, the norms and the position embedding.

    Pure bf16 (residual stream included) measured 1.02% relative token error on ViT-B/16 (random init,
    real frames): the rounding of the running sum accumulates over the 12 blocks. Keeping the sum in fp32
    brings it to ~0.62% at nearly the same speed (bench/encoder.py records both). The blocks' linears are
    `Bf16Linear`s (fc1 with its GELU fused in); their bf16 outputs join the fp32 residual stream by type
    promotion in the block's own `x + ...`, so no separate cast back runs."""
    blocks = getattr(vit, "blocks", [])
    parts = [getattr(vit, "patch_embed", None)] + [getattr(block, name, None) for block in blocks for name in ("attn", "mlp")]
    if not blocks or not all(isinstance(p, nn.Module) for p in parts):
        vit.to(torch.bfloat16)  # not the timm ViT block layout: bf16 throughout, inputs cast by forward
        return
    vit.patch_embed.to(torch.bfloat16)
    vit.patch_embed.register_forward_pre_hook(_cast_inputs)
    vit.patch_embed.register_forward_hook(_fp32_output)
    for block in blocks:
        mlp = block.mlp
        fuse_gelu = isinstance(getattr(mlp, "fc1", None), nn.Linear) and type(getattr(mlp, "act", None)) is nn.GELU \
            and mlp.act.approximate == "none"
        for parent in (block.attn, mlp):
            for name, child in list(parent.named_children()):
                if type(child) is nn.Linear:
                    setattr(parent, name, Bf16Linear(child, gelu=fuse_gelu and child is mlp.fc1))
        if fuse_gelu:
            mlp.act = nn.Identity()


class FrozenViTBackbone(nn.Module):
    """timm ViT -> patch tokens [B, N_v, D_v] fp32 (196 x 768 for ViT-B/16 at 224 px).

    `load_weights=False` builds the architecture only (no file read, no download): the caller fills the
    weights, e.g. `KeplerEncoder.from_pretrained` from its self-contained model.safetensors."""

    def __init__(self, config: KeplerEncoderConfig, load_weights: bool = True):
        super().__init__()
        self.precision = resolve_backbone_precision(config.backbone_precision)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.backbone_seed)  # a random backbone is reproducible from the config
            # create_pretrained may normalise config (hf-hub: name -> architecture + weights repo; the
            # checkpoint's model_args into backbone_kwargs) so that the config alone rebuilds this
            # architecture; it returns None, drawing no random numbers, when the config names no weights.
            self.vit = create_pretrained(config) if load_weights else None
            if self.vit is None:
                if load_weights:
                    logger.warning("backbone %s: no weights given, randomly initialised (seed %d); pass backbone_weights "
                                   "for real features", config.backbone, config.backbone_seed)
                self.vit = timm.create_model(config.backbone, pretrained=False, num_classes=0,
                                             img_size=config.image_size, **config.backbone_kwargs)
        self.name = config.backbone
        self.image_size = config.image_size
        self.compile = config.backbone_compile
        self._compiled = (None, None)  # (weights version key, compiled forward_features)
        self.vit.requires_grad_(False)
        self.vit.eval()
        if self.precision == "bf16":
            _bf16_compute(self.vit)
        elif self.precision == "int8":
            _int8_compute(self.vit)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def patch_size(self) -> int | None:
        """The smallest side of one patch (timm ViTs), or None for other layouts."""
        patch = getattr(getattr(self.vit, "patch_embed", None), "patch_size", None)
        return min(patch) if patch else None

    @property
    def vision_dim(self) -> int:
        return self.vit.embed_dim

    @property
    def num_tokens(self) -> int:
        return self.vit.patch_embed.num_patches

    @property
    def input_dtype(self) -> torch.dtype:
        """The dtype `vit.forward_features` takes: fp32, or bf16 for a non-ViT-layout model held in bf16."""
        return self.vit.pos_embed.dtype if hasattr(self.vit, "pos_embed") else next(self.vit.parameters()).dtype

    def train(self, mode: bool = True):
        """Always eval: the backbone is frozen whatever the outer module does."""
        return super().train(False)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """Images under `lerobot_kepler.spec.images`' contract (uint8 0..255 or float in [0, 1]) -> normalised [B, 3, S, S] float."""
        pixels = as_image_batch(images)  # the one input contract (badinput)
        pixels = pixels.to(self.mean.device)
        if pixels.shape[-2:] != (self.image_size, self.image_size):
            # contiguous first: resizing a channel-last [B, H, W, 3] view is ~1.5x slower, same values
            pixels = F.interpolate(pixels.contiguous(), size=(self.image_size, self.image_size), mode="bilinear", antialias=True)
        return torch.sub(pixels, self.mean).div_(self.std)  # a new tensor: never writes into the caller's

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Images -> patch tokens [B, N_v, D_v] fp32 (prefix tokens dropped, after the final norm)."""
        tokens = self._forward_features()(self.preprocess(images).to(self.input_dtype))
        return tokens[:, self.vit.num_prefix_tokens :].float()

    def _forward_features(self):
        """`vit.forward_features`, or with `backbone_compile` its torch.compile'd form (inductor with the
        weights frozen in as constants, so oneDNN-packed and fused with the norms and casts around them),
        compiled on first use and again whenever the weights change."""
        if not self.compile:
            return self.vit.forward_features
        key = tuple((p.data_ptr(), p._version) for p in self.vit.parameters())
        if self._compiled[0] != key:
            self._compiled = (key, torch.compile(self.vit.forward_features, options={"freezing": True}))
        return self._compiled[1]

    def __getstate__(self) -> dict:
        """Copies and pickles leave the compiled function behind; the copy compiles its own on first use."""
        return {**super().__getstate__(), "_compiled": (None, None)}

    def weights_hash(self) -> str:
        """sha256 over the weights as held (names, shapes, dtypes, bytes): identifies the features a cache
        holds. bf16 and fp32 copies of the same weights hash differently, as their tokens differ; a
        pretrained tag is only a name, so the architecture without it is hashed."""
        digest = hashlib.sha256(split_model_name_tag(self.name)[0].encode())
        if self.precision == "int8":  # its weights are held in fp32, its tokens are not fp32's
            digest.update(b"int8 dynamic linears")
        for key, value in sorted(self.vit.state_dict().items()):
            digest.update(key.encode())
            digest.update(f"{tuple(value.shape)} {value.dtype}".encode())
            digest.update(value.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
        return digest.hexdigest()
