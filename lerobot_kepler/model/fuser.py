"""The cross-attention fuser (Section "Architecture", eqs. (3)-(9)), Perceiver-style.

M learned queries cross-attend, through L pre-norm blocks, to the context C = [T_v ‖ T_m ‖ T_e (‖ T_s)] of
projected vision, motor, ee (and, with `scene_dim > 0`, scene) tokens, then are mean-pooled into z. The
scene vector enters as one token per entry, its value scaling a learned per-entry direction (eq. (4)'s
W_s for a width-1 input) plus a per-entry position, so a padded entry is one invalid token. One extra always-visible learned
null key/value is appended to C: the paper leaves open what a query does when every key is blocked
(z_v of a robot with no camera frame, or a fully hidden context); the null key makes that case finite
by construction instead of relying on softmax/SDPA edge behaviour.

Mask convention: every mask in this module is True = valid / may attend (the chunk-packet convention).
The block mask of eq. (6) is its negation, applied in one place (`CrossAttention`: SDPA's boolean
mask, or -inf logits on the explicit path that also returns the attention weights).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from collections.abc import Iterable

import torch
import torch.nn.functional as F
from einops import rearrange, repeat
from torch import nn

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.spec.latents import MODALITIES, SCENE, present


@dataclass
class Context:
    """Projected token set of eq. (5): tokens [B, N, d], valid [B, N] (True = valid), per-modality slices
    (one for each of MODALITIES; an absent modality's is empty)."""

    tokens: torch.Tensor
    valid: torch.Tensor
    slices: dict[str, slice]

    def modality(self, k: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Tokens [B, N_k, d] and validity [B, N_k] of modality k (for per-modality SIGReg and targets)."""
        return self.tokens[:, self.slices[k]], self.valid[:, self.slices[k]]


class CrossAttention(nn.Module):
    """Multi-head cross-attention of queries [V, B, M, d] to one context [B, N, d] under V masks [V, B, N].

    The context is projected to keys/values once and shared by all V mask variants (z, each z^(\\k), z_v),
    which is what makes the training step cheap. The default path is `F.scaled_dot_product_attention`
    with the boolean mask, the V variants riding on the query axis ([B, h, V*M, c] against the one
    [B, h, N, c] keys): a 4-D call takes the fused (flash) kernel and never copies k, v V times (5-D
    inputs fall back to the unfused math path, which does).
    `return_attention=True` takes the explicit softmax path, which also returns the weights
    [V, B, h, M, N] (diagnostics). The two paths compute the same function (tested)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.scale = (dim // heads) ** -0.5
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_kv = nn.Linear(dim, 2 * dim, bias=False)
        self.to_out = nn.Linear(dim, dim)

    def forward(self, queries: torch.Tensor, context: torch.Tensor, attend: torch.Tensor, return_attention: bool = False):
        v_ = queries.shape[0]
        q = rearrange(self.to_q(queries), "v b m (h c) -> v b h m c", h=self.heads)
        k, v = rearrange(self.to_kv(context), "b n (two h c) -> two b h n c", two=2, h=self.heads)
        allowed = attend[:, :, None, None, :]  # [V, B, 1, 1, N]; eq. (6) [eq:fuse]: blocked keys get no weight
        if return_attention:
            logits = torch.einsum("vbhmc,bhnc->vbhmn", q, k) * self.scale
            weights = logits.masked_fill(~allowed, float("-inf")).softmax(dim=-1)
            out = torch.einsum("vbhmn,bhnc->vbhmc", weights, v)
        else:
            fused = F.scaled_dot_product_attention(rearrange(q, "v b h m c -> b h (v m) c"), k, v, scale=self.scale,
                                                   attn_mask=repeat(attend, "v b n -> b 1 (v m) n", m=q.shape[3]))
            out = rearrange(fused, "b h (v m) c -> v b h m c", v=v_)
        out = self.to_out(rearrange(out, "v b h m c -> v b m (h c)"))
        return (out, weights) if return_attention else out


class FuserBlock(nn.Module):
    """One pre-norm block of eq. (6): Q~ = Q + CrossAttn(LN(Q), C, M); Q' = Q~ + FFN(LN(Q~))."""

    def __init__(self, dim: int, heads: int, ffn_mult: int):
        super().__init__()
        self.norm_attn = nn.LayerNorm(dim)
        self.attn = CrossAttention(dim, heads)
        self.norm_ffn = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn_mult * dim), nn.GELU(), nn.Linear(ffn_mult * dim, dim))

    def forward(self, queries, context, attend, return_attention: bool = False):
        attended = self.attn(self.norm_attn(queries), context, attend, return_attention=return_attention)
        attended, weights = attended if return_attention else (attended, None)
        queries = queries + attended
        queries = queries + self.ffn(self.norm_ffn(queries))
        return (queries, weights) if return_attention else queries


class KeplerFuser(nn.Module):
    """Tokenizer projections (eqs. (3)-(5)) + M queries through L blocks + mean pool (eqs. (6)-(7))."""

    def __init__(self, config: KeplerEncoderConfig):
        super().__init__()
        if config.vision_dim is None:
            raise ValueError("KeplerFuser needs config.vision_dim (KeplerEncoder fills it from the backbone)")
        d = config.dim
        self.config = config
        self.proj_v = nn.Linear(config.vision_dim, d)  # W_v
        self.proj_m = nn.Linear(2 * config.motor_channels, d)  # W_m on phi_m = [x ⊙ v ‖ v]
        self.proj_e = nn.Linear(config.ee_channels, d)  # W_e
        self.modality_embed = nn.ParameterDict({k: nn.Parameter(torch.randn(d) * 0.02) for k in present(scene=False)})
        self.pos_m = nn.Parameter(torch.randn(config.motor_rows, d) * 0.02)
        self.pos_e = nn.Parameter(torch.randn(config.ee_rows, d) * 0.02)
        self.null_token = nn.Parameter(torch.randn(d) * 0.02)
        self.queries = nn.Parameter(torch.randn(config.num_queries, d) * 0.02)  # Q^(0) = {xi_i}
        self.blocks = nn.ModuleList(FuserBlock(d, config.heads, config.ffn_mult) for _ in range(config.depth))
        self.modalities = present(config.scene_dim > 0)
        if config.scene_dim:  # created last, so the other weights start as those of an encoder without a scene
            self.modality_embed[SCENE] = nn.Parameter(torch.randn(d) * 0.02)
            self.proj_s = nn.Parameter(torch.randn(config.scene_dim, d))  # W_s: value x_i -> x_i * W_s[i]
            self.pos_s = nn.Parameter(torch.randn(config.scene_dim, d) * 0.02)

    def embed(self, vision_tokens, motor, motor_mask, ee, ee_mask, scene=None, scene_mask=None) -> Context:
        """Project the streams to width d and concatenate them (eqs. (3)-(5)).

        vision_tokens [B, N_v, D_v]; motor [B, 8, 3] or [B, 1, 8, 3]; motor_mask [B, 8, 3] bool;
        ee [B, 13, 15]; ee_mask [B, 13] bool; scene [B, S'] and scene_mask [B, S'] bool, read only by an
        encoder with scene_dim = S > 0 (S' < S is padded with absent entries; absent: all S invalid).
        A motor row is a valid token if any of its channels is."""
        if motor.ndim == 4:
            motor = motor[:, 0]  # the singleton time axis of the packet
        motor_mask = motor_mask.to(motor.dtype)
        phi_m = torch.cat([motor * motor_mask, motor_mask], dim=-1)  # eq. (3) [eq:motorfeat]
        e = self.modality_embed
        t_v = self.proj_v(vision_tokens)
        dtype = t_v.dtype  # bf16 under autocast: the context stays in the dtype the key/value projections take
        t_v = t_v + e["v"].to(dtype)  # eq. (4) [eq:proj]
        t_m = self.proj_m(phi_m) + (e["m"] + self.pos_m).to(dtype)
        t_e = self.proj_e(ee * ee_mask[..., None].to(ee.dtype)) + (e["e"] + self.pos_e).to(dtype)
        b, n_v = vision_tokens.shape[:2]
        valid_v = torch.ones(b, n_v, dtype=torch.bool, device=vision_tokens.device)
        parts, valids = [t_v, t_m, t_e], [valid_v, motor_mask.bool().any(-1), ee_mask.bool()]
        if self.config.scene_dim:
            t_s, valid_s = self.embed_scene(scene, scene_mask, b, vision_tokens.device)
            parts.append(t_s.to(dtype))
            valids.append(valid_s)
        tokens = torch.cat(parts, dim=1)  # eq. (5) [eq:context]
        valid = torch.cat(valids, dim=1)
        ends = list(itertools.accumulate(p.shape[1] for p in parts))
        ends += [ends[-1]] * (len(MODALITIES) - len(parts))  # an absent scene: an empty slice
        slices = {k: slice(start, end) for k, start, end in zip(MODALITIES, [0, *ends], ends)}
        return Context(tokens, valid, slices)

    def embed_scene(self, scene, scene_mask, b: int, device) -> tuple[torch.Tensor, torch.Tensor]:
        """Scene tokens T_s [B, S, d] and their validity [B, S]: entry i is x_i * W_s[i] + pos_s[i] + e_s
        (eq. (4) per entry); entries beyond the given width, or not given at all, are invalid."""
        width = self.config.scene_dim
        values = torch.zeros(b, width, device=device)
        valid = torch.zeros(b, width, dtype=torch.bool, device=device)
        if scene is not None:
            if scene.shape[-1] > width:
                raise ValueError(f"scene vector of width {scene.shape[-1]} for an encoder with scene_dim={width}")
            n, scene = scene.shape[-1], scene.to(device, torch.float32)
            valid[:, :n] = scene.isfinite() if scene_mask is None else scene_mask.to(device).bool() & scene.isfinite()
            values[:, :n] = torch.where(valid[:, :n], scene, 0.0)
        tokens = values[..., None] * self.proj_s + self.pos_s + self.modality_embed[SCENE]
        return tokens, valid

    @staticmethod
    def attend_mask(ctx: Context, hide: Iterable[str] = ()) -> torch.Tensor:
        """M_valid with the modalities in `hide` also blocked (eq. (8)): [B, N] bool, True = may attend."""
        attend = ctx.valid.clone()
        for k in hide:
            if k not in MODALITIES:
                raise ValueError(f"unknown modality {k!r}; modalities are {MODALITIES}")
            attend[:, ctx.slices[k]] = False
        return attend

    def pool(self, tokens: torch.Tensor, attend: torch.Tensor, return_attention: bool = False):
        """Fuse(C, M) of eqs. (6)-(7): tokens [B, N, d], attend [B, N] or [V, B, N] -> z [B, d] or [V, B, d].

        With return_attention=True also the per-block weights, a list of L tensors [B, h, M, N + 1]
        (or [V, B, h, M, N + 1]) whose last key is the null token."""
        queries = self.attend(tokens, attend, return_attention=return_attention)
        queries, weights = queries if return_attention else (queries, None)
        z = queries.mean(dim=-2)  # eq. (7) [eq:pool]: mean over the M queries
        return (z, weights) if return_attention else z

    def attend(self, tokens: torch.Tensor, attend: torch.Tensor, return_attention: bool = False):
        """The M query outputs Q^(L) of eq. (6) before the pool: tokens [B, N, d], attend [B, N] or
        [V, B, N] -> [B, M, d] or [V, B, M, d] (`pool` is their mean over M)."""
        single = attend.ndim == 2
        attend = attend[None] if single else attend
        n_variants, b = attend.shape[:2]
        context = torch.cat([tokens, self.null_token.to(tokens.dtype).expand(b, 1, -1)], dim=1)
        attend = torch.cat([attend, attend.new_ones(n_variants, b, 1)], dim=-1)
        queries = self.queries.expand(n_variants, b, -1, -1)
        weights = []
        for block in self.blocks:
            queries = block(queries, context, attend, return_attention=return_attention)
            if return_attention:
                queries, w = queries
                weights.append(w[0] if single else w)
        queries = queries[0] if single else queries
        return (queries, weights) if return_attention else queries

    def forward(self, ctx: Context, hide: Iterable[str] = ()) -> torch.Tensor:
        """z = Fuse(C, M_hide(S)) [B, d] (eq. (8))."""
        return self.pool(ctx.tokens, self.attend_mask(ctx, hide))
