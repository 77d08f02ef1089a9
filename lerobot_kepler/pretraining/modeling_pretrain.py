"""The network LeJEPA trains: a timm ViT, its pooled patch tokens, and a BatchNorm MLP projector.

The embedding is the mean of the patch tokens after the final norm (`forward_features` without
the prefix tokens): the PT-ViT feature probes read and the tokens the Kepler fuser attends to,
so the objective shapes what downstream uses. (LeJEPA's minimal example embeds with a linear
head on the class token; ours has no head, so the exported backbone is the plain timm model.)
SIGReg and the invariance term act on the projector output (LeJEPA's minimal reference: MLP(D, [2048, 2048,
proj_dim]) with BatchNorm); the projector is dropped at export.
"""

from __future__ import annotations

import timm
import torch
from torch import nn
from torchvision.ops import MLP

from lerobot_kepler.model.backbone_weights import create_pretrained
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.pretraining.configuration_pretrain import LOCAL_SIZE_RATIO, PretrainConfig


def create_vit(cfg: PretrainConfig) -> tuple[nn.Module, str, dict]:
    """(ViT to train, its timm architecture name, its timm kwargs) for `cfg`.

    Weights, when `cfg` names any (a file, folder, hub repo, or a timm pretrained tag), load through
    `backbone_weights.create_pretrained`, i.e. timm's own pretrained path, which also reads a timm
    folder's `model_args`. The model trained here additionally has `dynamic_img_size`, so one network
    embeds the global and the smaller local views; export rebuilds it without (export.py)."""
    source = KeplerEncoderConfig(backbone=cfg.backbone, backbone_kwargs=dict(cfg.model_kwargs), image_size=cfg.image_size,
                          backbone_weights=cfg.backbone_weights)
    loaded = create_pretrained(source)  # None without weights; normalises source's name and kwargs
    vit = timm.create_model(source.backbone, pretrained=False, num_classes=0, img_size=cfg.image_size,
                            dynamic_img_size=True, **source.backbone_kwargs)
    if loaded is not None:
        vit.load_state_dict(loaded.state_dict())
    return vit, source.backbone, dict(source.backbone_kwargs)


def local_view_size(cfg: PretrainConfig, patch: int) -> int:
    """Side of the local views: cfg.local_size, else LOCAL_SIZE_RATIO of image_size rounded to whole patches."""
    if cfg.local_size is not None:
        return cfg.local_size
    return max(patch, round(cfg.image_size * LOCAL_SIZE_RATIO / patch) * patch)


class LeJEPANet(nn.Module):
    """views -> (embeddings [V, B, D], projections [V, B, K]); `embed` gives the probe feature [B, D]."""

    def __init__(self, vit: nn.Module, proj_hidden: int, proj_dim: int):
        super().__init__()
        self.vit = vit
        self.projector = MLP(vit.embed_dim, [proj_hidden, proj_hidden, proj_dim], norm_layer=nn.BatchNorm1d)

    @property
    def patch_size(self) -> int:
        return self.vit.patch_embed.patch_size[0]

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """Normalised images [B, 3, H, W] -> mean-pooled patch tokens [B, D]."""
        return self.vit.forward_features(images)[:, self.vit.num_prefix_tokens :].mean(1)

    def forward(self, global_views: torch.Tensor, local_views: torch.Tensor | None = None):
        """global_views [G, B, 3, S, S], local_views [L, B, 3, s, s] -> ([G+L, B, D], [G+L, B, K])."""
        groups = [global_views] if local_views is None else [global_views, local_views]
        emb = torch.cat([self.embed(g.flatten(0, 1)).unflatten(0, g.shape[:2]) for g in groups])
        proj = self.projector(emb.flatten(0, 1)).unflatten(0, emb.shape[:2])
        return emb, proj
