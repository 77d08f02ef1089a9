"""Diagnostic PNGs of a trained encoder on a dataset, each with its recipe in the caption.

- attention.png: per frame, the frame | the fuser's final-block cross-attention over the vision
  patches (mean over heads and queries) overlaid | the backbone's last-block CLS-to-patch attention
  (mean over heads) overlaid, when the backbone has a CLS token (diagnostics.attention).
- patch_pca.png: per frame, the frame | patch-feature PCA of each feature space (diagnostics.patch_pca).
- pca_gripper.png: PCA of held-out z_v within one robot coloured by gripper width (the probe
  report's own figure function, evaluation.figures.pca_figure).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from lerobot_kepler.plotting import plt
from lerobot_kepler.diagnostics.attention import cls_attention, fuser_attention, grid_shape
from lerobot_kepler.diagnostics.patch_pca import PERCENTILES, feature_spaces, pca_rgb

ATTENTION_CAPTION = ("Fuser: softmax(qk^T) of the final block's {m} queries over the {n} vision patches for z_v "
                     "(state hidden), mean over heads and queries. Backbone: last-block CLS-to-patch self-attention, "
                     "mean over heads (timm attention, softmax captured at attn_drop). Maps bilinearly upsampled from "
                     "the {g} patch grid, each scaled to its own max; raw attention is not an importance attribution.")
PCA_CAPTION = ("Per-patch features of these frames -> top 3 PCA components (one fit per feature space, jointly over "
               "the frames) -> RGB, each component normalised between its {lo:g} and {hi:g} percentiles, bicubic "
               "upsampling from the {g} patch grid to the image.")


def _overlay(ax, frame: np.ndarray, heat: np.ndarray, grid: tuple[int, int], title: str) -> None:
    h, w = frame.shape[:2]
    up = F.interpolate(torch.as_tensor(heat, dtype=torch.float32).view(1, 1, *grid), size=(h, w), mode="bilinear",
                       align_corners=False)[0, 0].numpy()
    ax.imshow(frame)
    ax.imshow(up / max(float(up.max()), 1e-12), cmap="inferno", alpha=0.55, vmin=0, vmax=1)
    ax.set_title(title, fontsize=8)
    ax.axis("off")


def _caption(fig, text: str) -> None:
    fig.text(0.01, 0.005, text, fontsize=6.5, wrap=True, va="bottom")


def attention_figure(path: Path, encoder, frames: np.ndarray) -> Path:
    """frames [B, H, W, 3] uint8 -> attention.png."""
    images = torch.as_tensor(frames)
    fuser = fuser_attention(encoder, images).cpu().numpy()
    cls = cls_attention(encoder, images)
    grid = grid_shape(encoder)
    cols = 3 if cls is not None else 2
    fig, axes = plt.subplots(len(frames), cols, figsize=(2.6 * cols, 2.2 * len(frames) + 0.8), squeeze=False)
    for i, frame in enumerate(frames):
        axes[i][0].imshow(frame)
        axes[i][0].set_title("frame", fontsize=8)
        axes[i][0].axis("off")
        _overlay(axes[i][1], frame, fuser[i], grid, "Kepler fuser cross-attention")
        if cls is not None:
            _overlay(axes[i][2], frame, cls[i].cpu().numpy(), grid, "backbone CLS attention")
    cfg = encoder.config
    _caption(fig, ATTENTION_CAPTION.format(m=cfg.num_queries, n=grid[0] * grid[1], g=f"{grid[0]}x{grid[1]}")
             + ("" if cls is not None else " This backbone has no CLS token."))
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def patch_pca_figure(path: Path, encoder, frames: np.ndarray, linear_head: str | Path | None = None) -> Path:
    """frames [B, H, W, 3] uint8 -> patch_pca.png (columns: frame, then each feature space)."""
    spaces = feature_spaces(encoder, torch.as_tensor(frames), linear_head)
    grid = grid_shape(encoder)
    rgb = {name: pca_rgb(feats, grid, frames.shape[1:3]) for name, feats in spaces.items()}
    cols = 1 + len(rgb)
    fig, axes = plt.subplots(len(frames), cols, figsize=(2.6 * cols, 2.2 * len(frames) + 0.8), squeeze=False)
    for i, frame in enumerate(frames):
        axes[i][0].imshow(frame)
        axes[i][0].set_title("frame", fontsize=8)
        for j, (name, images) in enumerate(rgb.items(), start=1):
            axes[i][j].imshow(images[i])
            axes[i][j].set_title(name, fontsize=8)
        for ax in axes[i]:
            ax.axis("off")
    note = "" if linear_head else " No linear-head weights given: that column is omitted."
    _caption(fig, PCA_CAPTION.format(lo=PERCENTILES[0], hi=PERCENTILES[1], g=f"{grid[0]}x{grid[1]}") + note)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
