"""Patch-feature PCA images (paper, Figure "pcacompare"; the DINO/DINOv2 patch-PCA convention).

Recipe: the per-patch features of the shown frames are reduced to their top 3 principal components
(scikit-learn PCA, fit jointly on those frames' patches, one fit per feature space since the widths
differ), each component normalised to [0, 1] between its 2nd and 98th percentile and clipped, then
the [3, rows, cols] patch grid is upsampled bicubically to the image size. `adjacent_sharpness` scores
the grid before upsampling (the paper's "mean adjacent-patch distance in the normalized PCA image").

Feature spaces: the frozen backbone's patch tokens; the linear-head baseline (its trained D_v -> 256
projection applied to every patch, when its weights are given); Kepler's vision projection
proj_v(patch) + e_v (eq. (4)), the last point where a patch grid exists before the fuser pools it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file
from sklearn.decomposition import PCA

from lerobot_kepler.model.modeling_kepler import KeplerEncoder

PERCENTILES = (2.0, 98.0)


def pca_grid(patches: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """patches [B, N_v, D] -> the normalised top-3 PCA image on the patch grid [B, rows, cols, 3] in [0, 1]."""
    b, n, d = patches.shape
    comps = PCA(n_components=3, random_state=0).fit_transform(patches.reshape(b * n, d).astype(np.float64))
    lo, hi = np.percentile(comps, PERCENTILES, axis=0)
    comps = np.clip((comps - lo) / np.maximum(hi - lo, 1e-12), 0.0, 1.0)
    return comps.reshape(b, *grid, 3)


def pca_rgb(patches: np.ndarray, grid: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """patches [B, N_v, D] -> RGB images [B, H, W, 3] in [0, 1] by the module recipe."""
    grid_img = torch.from_numpy(pca_grid(patches, grid)).permute(0, 3, 1, 2).float()
    up = F.interpolate(grid_img, size=size, mode="bicubic", align_corners=False).clamp(0, 1)
    return up.permute(0, 2, 3, 1).numpy()


def adjacent_sharpness(grid_rgb: np.ndarray) -> float:
    """The paper's patch-to-patch sharpness: the mean Euclidean distance between horizontally and
    vertically adjacent patches of the normalised PCA image [B, rows, cols, 3] (on the patch grid, before
    the bicubic upsampling, which would smooth it). 0 for a constant image; paper: 0.325 for Kepler's
    proj_v against 0.246 for the frozen ViT."""
    across = np.linalg.norm(np.diff(grid_rgb, axis=2), axis=-1)  # [B, rows, cols - 1]
    down = np.linalg.norm(np.diff(grid_rgb, axis=1), axis=-1)  # [B, rows - 1, cols]
    return float(np.concatenate([across.reshape(-1), down.reshape(-1)]).mean())


@torch.no_grad()
def feature_spaces(encoder: KeplerEncoder, images: torch.Tensor, linear_head: str | Path | None = None) -> dict[str, np.ndarray]:
    """{name: per-patch features [B, N_v, D]}: backbone, linear head (if weights given), Kepler proj_v + e_v."""
    tokens = encoder.backbone(images.to(encoder.device))
    fuser = encoder.fuser
    spaces = {"backbone patch tokens": tokens}
    if linear_head is not None:
        head = load_file(str(linear_head))
        spaces["linear head W x + b"] = tokens @ head["weight"].T.to(tokens) + head["bias"].to(tokens)
    spaces["Kepler proj_v(x) + e_v"] = fuser.proj_v(tokens) + fuser.modality_embed["v"]  # eq. (4)
    return {k: v.float().cpu().numpy() for k, v in spaces.items()}


def patch_sharpness(spaces: dict[str, np.ndarray], grid: tuple[int, int]) -> dict[str, float]:
    """{feature space: adjacent_sharpness of its normalised PCA grid} for `feature_spaces`' output."""
    return {name: adjacent_sharpness(pca_grid(feats, grid)) for name, feats in spaces.items()}
