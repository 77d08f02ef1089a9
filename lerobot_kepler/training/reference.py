"""A straightforward implementation of the same training loss, for the speed benchmark and as a check.

It computes what `objective.KeplerObjective` computes, the plain way: `nn.MultiheadAttention` blocks,
and one full forward (projection of the context included) per latent z, z^(\\v), z^(\\m), z^(\\e) and
per EMA target (and z^(\\s) with a scene). Built from a `KeplerObjective`, it starts with the same weights, so both give the
same loss values; the fast objective differs only in sharing the context projection and running all
hide-variants as one batched attention.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from lerobot_kepler.model.fuser import FuserBlock, KeplerFuser
from lerobot_kepler.model.predictors import TARGET_HIDES, pooled_modality
from lerobot_kepler.spec.latents import ONLINE, variants
from lerobot_kepler.training.objective import KeplerObjective, batch_streams


class MHABlock(nn.Module):
    """The pre-norm block of eq. (6) with `nn.MultiheadAttention`, weights copied from a `FuserBlock`."""

    def __init__(self, block: FuserBlock):
        super().__init__()
        dim = block.attn.to_q.in_features
        self.norm_attn = copy.deepcopy(block.norm_attn)
        self.attn = nn.MultiheadAttention(dim, block.attn.heads, bias=False, batch_first=True)
        with torch.no_grad():
            self.attn.in_proj_weight.copy_(torch.cat([block.attn.to_q.weight, block.attn.to_kv.weight]))
            self.attn.out_proj.weight.copy_(block.attn.to_out.weight)
        self.out_bias = nn.Parameter(block.attn.to_out.bias.detach().clone())
        self.norm_ffn = copy.deepcopy(block.norm_ffn)
        self.ffn = copy.deepcopy(block.ffn)

    def forward(self, queries, context, attend):
        q = self.norm_attn(queries)
        attended, _ = self.attn(q, context, context, key_padding_mask=~attend, need_weights=False)  # True = ignore
        queries = queries + attended + self.out_bias
        return queries + self.ffn(self.norm_ffn(queries))


def reference_fuser(fuser: KeplerFuser) -> KeplerFuser:
    """A copy of `fuser` whose blocks are `MHABlock`s; use it through `reference_encode` only."""
    ref = copy.deepcopy(fuser)
    ref.blocks = nn.ModuleList(MHABlock(block) for block in fuser.blocks)
    return ref


def reference_encode(fuser: KeplerFuser, batch: dict, hide) -> tuple[torch.Tensor, object]:
    """One full forward: embed the streams, block hidden + invalid keys, M queries through L blocks, mean."""
    ctx = fuser.embed(*batch_streams(batch))
    attend = fuser.attend_mask(ctx, hide)
    b = attend.shape[0]
    context = torch.cat([ctx.tokens, fuser.null_token.expand(b, 1, -1)], dim=1)
    attend = torch.cat([attend, attend.new_ones(b, 1)], dim=1)
    queries = fuser.queries.expand(b, -1, -1)
    for block in fuser.blocks:
        queries = block(queries, context, attend)
    return queries.mean(dim=1), ctx


class ReferenceObjective(KeplerObjective):
    """Same loss as `KeplerObjective` (same heads, SIGReg, weights at construction), computed plainly."""

    def __init__(self, objective: KeplerObjective):
        nn.Module.__init__(self)
        self.config = objective.config
        self.modalities = objective.modalities
        self.fuser = reference_fuser(objective.fuser)
        self.heads = copy.deepcopy(objective.heads)
        self.target_fuser = reference_fuser(objective.target_fuser)
        self.target_fuser.requires_grad_(False)
        self.sigreg = copy.deepcopy(objective.sigreg)
        self.moments = copy.deepcopy(objective.moments)

    @torch.no_grad()
    def targets(self, batch: dict) -> dict[str, torch.Tensor]:
        out = {}
        for k in self.modalities:  # one full EMA forward per target
            z_k, ctx = reference_encode(self.target_fuser, batch, TARGET_HIDES[k])
            out[k] = pooled_modality(ctx, k)[0] if self.config.target == "projection" else z_k
        return out

    def forward(self, batch: dict, step: int) -> dict[str, torch.Tensor]:
        latents = {}
        for name, hide in variants(ONLINE, self.modalities).items():  # one full online forward per hide-variant
            latents[name], ctx = reference_encode(self.fuser, batch, hide)
        return self.combine(ctx, latents, self.targets(batch), step)
