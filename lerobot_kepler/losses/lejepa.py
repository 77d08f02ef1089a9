"""LeJEPA's multi-view objective: every view predicts the mean of the global views, plus SIGReg.

For V views of each of B images, projections z [V, B, K] (the first `num_global` views global):

    invariance = mean over views, images, dims of (mean_{g < num_global} z_g - z_v)^2
    sigreg     = mean over views of SIGReg(z_v)              (losses/sigreg.py, per view's batch)
    loss       = (1 - lambda) * invariance + lambda * sigreg

as in LeJEPA's minimal reference implementation (rbalestr-lab/lejepa: `inv_loss = (proj.mean(0) -
proj).square().mean()`, `lejepa_loss = sigreg * lamb + inv * (1 - lamb)`), with the target restricted
to the global views as in the paper's multi-crop setting. No stop-gradient and no EMA: the
target is the live mean (LeJEPA removes those heuristics).

Used by the backbone pretrainer (pretraining/) and the frozen-backbone linear-head baseline
(evaluation/extractors/linear_head.py); the view counts, crop scales and lambda below are their defaults.
"""

from __future__ import annotations

import torch

from lerobot_kepler.losses.sigreg import SlicedEppsPulley

# lambda: LeJEPA's single trade-off hyper-parameter, 0.02-0.05 in the paper's sweeps and code
# (LeJEPA's minimal reference recommends 0.02 for ViT-S on Imagenette).
# 0.05, the top of that range, because our corpora are small and collapse is the risk there.
LEJEPA_LAMBDA = 0.05
# Views: the paper's multi-crop uses 2 global and several local views; 2 global
# as in the paper, 4 local to keep a CPU run cheap (LeJEPA's minimal reference trains with V=4 views in total).
GLOBAL_VIEWS, LOCAL_VIEWS = 2, 4
# Crop area fractions of RandomResizedCrop: LeJEPA's minimal reference draws every view from (0.08, 1.0); the
# multi-crop split of that range into global (large) and local (small) crops follows DINO/LeJEPA.
GLOBAL_SCALE, LOCAL_SCALE = (0.3, 1.0), (0.05, 0.3)


def lejepa_terms(z: torch.Tensor, num_global: int, sigreg: SlicedEppsPulley, step: int,
                 lam: float = LEJEPA_LAMBDA) -> dict[str, torch.Tensor]:
    """z [V, B, K] projections (views first, the first `num_global` global) -> {loss, invariance, sigreg}.

    `step` seeds SIGReg's slice directions (the same on every rank, and again after a resume)."""
    if z.ndim != 3 or not 1 <= num_global <= z.shape[0]:
        raise ValueError(f"expected projections [V, B, K] with 1 <= num_global <= V, got {tuple(z.shape)}, {num_global}")
    z = z.float()
    target = z[:num_global].mean(0, keepdim=True)  # [1, B, K]
    invariance = (target - z).square().mean()
    spread = torch.stack([sigreg(view, step=step) for view in z]).mean()
    return {"loss": (1 - lam) * invariance + lam * spread, "invariance": invariance, "sigreg": spread}
