"""Is the fuser's attention the register / attention-sink effect? (paper, "Attention maps").

ViTs can park global information in a few high-norm background patches (registers); attention that
lands where nothing happens could be that. The paper's two checks, on held-out frames of many scenes:

1. attention against patch-token norms, per frame: Spearman rho between the fuser's attention over the
   N_v patches (diagnostics.attention.fuser_attention) and the L2 norms of the backbone's patch tokens,
   and the overlap of the top-10 patches of each (|top10(a) ∩ top10(norm)| / 10; chance 10 / N_v).
   Paper: mean rho 0.15, overlap 0.12 against chance 0.05.
2. what the maps follow: the mean Pearson correlation of attention maps between frames of the same
   scene and between frames of different scenes of one configuration (paper 0.36 vs 0.12: attention
   tracks scene content), and the same across-scene correlation of the norm maps (paper 0.45: the
   high-norm positions are fixed across scenes).

`pick_frames` draws the frames (up to `frames_per_scene` evenly spaced in each of up to `scenes`
held-out scenes); `register_stats` computes everything from arrays, so it is tested on maps with a
known answer.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import stats

from lerobot_kepler.diagnostics.attention import fuser_attention

TOP_K = 10
SCENES, FRAMES_PER_SCENE = 12, 8  # the paper: 96 held-out frames spanning 12 scenes


def pick_frames(held_out: np.ndarray, scene: np.ndarray, scenes: int = SCENES, frames_per_scene: int = FRAMES_PER_SCENE) -> np.ndarray:
    """Row indices: up to `frames_per_scene` evenly spaced rows of each of up to `scenes` held-out scenes
    (evenly spaced over the sorted scene ids)."""
    held = np.flatnonzero(held_out)
    ids = np.unique(scene[held])
    ids = ids[np.linspace(0, len(ids) - 1, min(scenes, len(ids))).round().astype(int)] if len(ids) else ids
    out = []
    for s in ids:
        rows = held[scene[held] == s]
        out.append(rows[np.linspace(0, len(rows) - 1, min(frames_per_scene, len(rows))).round().astype(int)])
    return np.unique(np.concatenate(out)) if out else np.zeros(0, dtype=int)


@torch.no_grad()
def attention_and_norms(encoder, tokens: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Backbone patch tokens [B, N_v, D_v] -> (fuser attention on z_v [B, N_v], token L2 norms [B, N_v])."""
    attention = fuser_attention(encoder, {"vision_tokens": tokens})
    return attention.float().cpu().numpy(), tokens.float().norm(dim=-1).cpu().numpy()


def _top(maps: np.ndarray, k: int) -> np.ndarray:
    return np.argsort(-maps, axis=1)[:, :k]


def _mean_pair_corr(maps: np.ndarray, same: np.ndarray) -> float:
    """Mean Pearson correlation over the frame pairs (i < j) where `same` [F, F] is True (NaN if none)."""
    corr = np.corrcoef(maps)
    upper = np.triu(np.ones_like(same, dtype=bool), k=1)
    pick = same & upper & np.isfinite(corr)
    return float(corr[pick].mean()) if pick.any() else float("nan")


def register_stats(attention: np.ndarray, norms: np.ndarray, scene: np.ndarray, config: np.ndarray, top_k: int = TOP_K) -> dict:
    """attention, norms [F, N_v] of F frames with their scene and configuration [F] -> the module's numbers."""
    attention, norms = np.asarray(attention, np.float64), np.asarray(norms, np.float64)
    scene, config = np.asarray(scene), np.asarray(config)
    rho = [stats.spearmanr(a, n).statistic for a, n in zip(attention, norms)]
    overlap = [len(set(a) & set(n)) / top_k for a, n in zip(_top(attention, top_k), _top(norms, top_k))]
    same_scene = scene[:, None] == scene[None, :]
    other_scene = (config[:, None] == config[None, :]) & ~same_scene
    return {
        "n_frames": int(len(attention)), "n_scenes": int(len(np.unique(scene))), "n_patches": int(attention.shape[1]),
        "spearman_attention_norm": float(np.nanmean(rho)),
        "top_k": top_k, "top_k_overlap": float(np.mean(overlap)), "top_k_chance": top_k / attention.shape[1],
        "attention_corr_within_scene": _mean_pair_corr(attention, same_scene),
        "attention_corr_across_scenes": _mean_pair_corr(attention, other_scene),
        "norm_corr_across_scenes": _mean_pair_corr(norms, other_scene),
    }
