"""`vision_only_views`: a vision-only control with a real learning signal (LeJEPA multi-view on z).

The paper's `vision_only` control trains with motor and ee permanently masked, so its prediction
terms have no samples (pred_m, pred_e) or a constant target (pred_v sees only the null token): it is
trained by SIGReg alone. This control instead trains the same fuser with LeJEPA's multi-view
objective (`lerobot_kepler.losses.lejepa.lejepa_terms`, the project's one implementation): several
crops of one frame are fused into z each, and every crop's z predicts the mean z of the frame's
global crops, plus SIGReg. State never enters.

Crops are taken in token space: a crop is a random rectangle of the backbone's patch-token grid
(14 x 14 for a ViT-B/16 at 224 px), realised as an attention mask over the cached tokens, so the
feature cache (one view per frame) serves unchanged and every view costs one more mask variant of
the batched attention, like the hide-variants of the fused objective. With 2 global and 2 local
crops a step runs 4 variants, the fused objective's z, z^(\\v), z^(\\m), z^(\\e): compute-matched.
Known limit: the backbone saw the whole frame, so patch tokens already mix global context; pixel
crops through the backbone would be stronger views but need V backbone passes per frame per epoch.
Crop areas follow LeJEPA's multi-crop split (losses/lejepa.py GLOBAL_SCALE, LOCAL_SCALE).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from lerobot_kepler.model.fuser import KeplerFuser
from lerobot_kepler.losses.sigreg import SlicedEppsPulley
from lerobot_kepler.losses.lejepa import GLOBAL_SCALE, LEJEPA_LAMBDA, LOCAL_SCALE, lejepa_terms
from lerobot_kepler.training.objective import ObjectiveConfig, batch_streams

GLOBAL_CROPS, LOCAL_CROPS = 2, 2  # 4 variants per step: compute-matched with the fused objective


def crop_masks(n_tokens: int, batch: int, scales: tuple[float, float], n_crops: int, generator: torch.Generator) -> torch.Tensor:
    """[n_crops, batch, n_tokens] bool: random axis-aligned rectangles of the square token grid whose
    area fraction is uniform in `scales` and aspect ratio log-uniform in [3/4, 4/3] (RandomResizedCrop)."""
    side = math.isqrt(n_tokens)
    if side * side != n_tokens:
        raise ValueError(f"token-space crops need a square patch grid, got {n_tokens} tokens")
    shape = (n_crops, batch)
    area = torch.empty(shape).uniform_(*scales, generator=generator) * n_tokens
    ratio = torch.exp(torch.empty(shape).uniform_(math.log(3 / 4), math.log(4 / 3), generator=generator))
    h = (area * ratio).sqrt().round().clamp(1, side).long()
    w = (area / ratio).sqrt().round().clamp(1, side).long()
    top = (torch.rand(shape, generator=generator) * (side - h + 1)).floor().long()
    left = (torch.rand(shape, generator=generator) * (side - w + 1)).floor().long()
    rows = torch.arange(side)[None, None, :, None]
    cols = torch.arange(side)[None, None, None, :]
    inside = ((rows >= top[..., None, None]) & (rows < (top + h)[..., None, None])
              & (cols >= left[..., None, None]) & (cols < (left + w)[..., None, None]))
    return inside.flatten(2)


class ViewsObjective(nn.Module):
    """The fuser trained by LeJEPA multi-view on its vision stream. `forward(batch, step)` -> loss terms.

    No EMA and no predictor heads (LeJEPA removes both); `update_target` is a no-op kept for the trainer."""

    def __init__(self, fuser: KeplerFuser, config: ObjectiveConfig):
        super().__init__()
        self.config = config
        self.fuser = fuser
        self.sigreg = SlicedEppsPulley(config.num_slices)

    def view_masks(self, ctx, step: int) -> torch.Tensor:
        """[V, B, N] attend masks: vision tokens inside each crop (state tokens stay blocked)."""
        n_v = ctx.slices["v"].stop - ctx.slices["v"].start
        b = ctx.tokens.shape[0]
        gen = torch.Generator().manual_seed(int(step) + 7919)
        crops = torch.cat([crop_masks(n_v, b, GLOBAL_SCALE, GLOBAL_CROPS, gen),
                           crop_masks(n_v, b, LOCAL_SCALE, LOCAL_CROPS, gen)]).to(ctx.tokens.device)
        attend = torch.zeros(len(crops), *ctx.valid.shape, dtype=torch.bool, device=ctx.tokens.device)
        attend[..., ctx.slices["v"]] = crops & ctx.valid[None, :, ctx.slices["v"]]
        return attend

    def forward(self, batch: dict, step: int) -> dict[str, torch.Tensor]:
        ctx = self.fuser.embed(*batch_streams(batch))
        z = self.fuser.pool(ctx.tokens, self.view_masks(ctx, step))  # [V, B, d]
        return lejepa_terms(z, GLOBAL_CROPS, self.sigreg, step, lam=LEJEPA_LAMBDA)

    def update_target(self, step: int, total_steps: int) -> None:
        return None
