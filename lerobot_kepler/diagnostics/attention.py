"""Where the encoder looks: the fuser's final-block cross-attention and the backbone's CLS attention.

- Fuser: the softmax(q k^T) weights of the last block's M queries over the N_v vision patches of the
  vision-only latent z_v (state hidden), averaged over heads and queries (paper, Figure
  "attncompare"). They come from the one attention implementation (`CrossAttention` with
  `return_attention=True`), not from a copy of it.
- Backbone: the last block's CLS-to-patch self-attention averaged over heads (DINO-style), read from
  timm's own attention module: its fused SDPA path is switched off for the call so the softmax runs
  through `attn_drop`, whose output a forward hook captures. None when the backbone has no CLS token.
"""

from __future__ import annotations

import contextlib

import torch

from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.spec.latents import Z_V


@torch.no_grad()
def fuser_attention(encoder: KeplerEncoder, images: torch.Tensor | dict) -> torch.Tensor:
    """Images [B, 3, H, W] or [B, H, W, 3] (or a packet {"vision_tokens": [B, N_v, D_v]}: tokens already
    computed) -> final-block attention on the vision patches [B, N_v] (mean over heads and queries; the
    remainder of each query's unit mass sits on the null token)."""
    ctx = encoder.context(images if isinstance(images, dict) else {"rgb": images})
    attend = encoder.fuser.attend_mask(ctx, Z_V)
    _, weights = encoder.fuser.pool(ctx.tokens, attend, return_attention=True)
    return weights[-1][..., ctx.slices["v"]].mean(dim=(1, 2))  # [B, h, M, N+1] -> [B, N_v]


@contextlib.contextmanager
def _capture_softmax(attn_module):
    """Run timm's Attention unfused and yield the list its attn_drop output (softmax weights) lands in."""
    captured = []
    handle = attn_module.attn_drop.register_forward_hook(lambda _m, _i, out: captured.append(out.detach()))
    fused = attn_module.fused_attn
    attn_module.fused_attn = False
    try:
        yield captured
    finally:
        attn_module.fused_attn = fused
        handle.remove()


@torch.no_grad()
def cls_attention(encoder: KeplerEncoder, images: torch.Tensor) -> torch.Tensor | None:
    """Last-block CLS-to-patch attention of the backbone, mean over heads [B, N_v]; None without a CLS token."""
    vit = encoder.backbone.vit
    if getattr(vit, "cls_token", None) is None:
        return None
    with _capture_softmax(vit.blocks[-1].attn) as captured:
        pixels = encoder.backbone.preprocess(images.to(encoder.device))
        vit.forward_features(pixels.to(getattr(encoder.backbone, "input_dtype", pixels.dtype)))  # as the backbone's own forward
    weights = captured[-1]  # [B, h, T, T]
    return weights[:, :, 0, vit.num_prefix_tokens:].float().mean(1)  # float: the backbone may run in bf16


def grid_shape(encoder: KeplerEncoder) -> tuple[int, int]:
    """The backbone's patch grid (rows, columns)."""
    return tuple(encoder.backbone.vit.patch_embed.grid_size)
