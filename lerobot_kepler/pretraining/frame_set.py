"""Camera frames of LeRobot datasets, decoded once per run into uint8 memory at the model's resolution.

Every frame is squashed to `size` x `size` exactly as the frozen backbone does downstream
(bilinear, antialiased; backbone.py `preprocess`), so held-out embeddings here are the PT-ViT
features a probe will read. Augmentations then crop this tensor on the fly, which keeps an
epoch free of video decoding. Memory: 3 * size^2 bytes a frame (12 KiB at 64 px, 147 KiB at 224 px).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from lerobot_kepler.data.datasets import find_datasets, load_dataset
from lerobot_kepler.data.frames import iter_frames


@dataclass
class FrameSet:
    """train [N, 3, S, S] uint8 (train groups only) and held_out [M, 3, S, S] uint8 (for RankMe)."""

    train: torch.Tensor
    held_out: torch.Tensor
    sources: list[str]  # "<dataset> <camera>: <train>/<held-out> frames (<split source>)" per camera


def _spaced(rows: np.ndarray, limit: int | None) -> np.ndarray:
    """At most `limit` evenly spaced entries of rows (all of them without a limit)."""
    if limit is None or len(rows) <= limit:
        return rows
    return rows[np.linspace(0, len(rows) - 1, limit).round().astype(int)]


def _squash(frames: np.ndarray, size: int) -> torch.Tensor:
    """[B, H, W, 3] uint8 -> [B, 3, size, size] uint8, resized like the backbone's preprocess."""
    pixels = torch.from_numpy(frames).permute(0, 3, 1, 2).float()
    if pixels.shape[-2:] != (size, size):
        pixels = F.interpolate(pixels, size=(size, size), mode="bilinear", antialias=True)
    return pixels.round().clamp(0, 255).to(torch.uint8)


def _decode(data, video_key: str, rows: np.ndarray, size: int, progress: bool) -> torch.Tensor:
    out = torch.empty((len(rows), 3, size, size), dtype=torch.uint8)
    if len(rows) == 0:
        return out
    slot = {int(r): i for i, r in enumerate(rows)}
    bar = tqdm(total=len(rows), desc=f"decode {data.name} {video_key}", unit="frame", disable=not progress)
    for got, frames in iter_frames(data.root, video_key, data.episode_index[rows], data.columns["timestamp"][rows],
                                   batch_size=64, fps=data.fps):
        out[[slot[int(r)] for r in rows[got]]] = _squash(frames, size)
        bar.update(len(got))
    bar.close()
    return out


def load_frames(datasets, size: int, video_keys: list[str] | None = None, max_frames: int | None = None,
                held_out_frames: int = 1024, progress: bool = True) -> FrameSet:
    """Decode the train-group frames (and a spaced sample of held-out ones) of every camera.

    The split is the data layer's (splits.csv (cfg, task, user) groups where present, else the
    hash split of episodes); `max_frames` caps train frames over all datasets, spread evenly."""
    roots = find_datasets(datasets)
    loaded = [load_dataset(root) for root in roots]
    cameras = []
    for data in loaded:
        keys = video_keys or data.video_keys
        if missing := [k for k in keys if k not in data.video_keys]:
            raise ValueError(f"{data.root}: no camera {missing} (it has {data.video_keys})")
        cameras += [(data, key) for key in keys]
    if not cameras:
        raise ValueError(f"{[str(r) for r in roots]}: no camera (video) features to pretrain on")
    total_train = sum(int((~data.held_out).sum()) for data, _ in cameras)
    if total_train == 0:
        raise ValueError(f"{[str(r) for r in roots]}: no train-group frames (every group is held out)")
    train, held, sources = [], [], []
    for data, key in cameras:
        share = lambda n, limit: None if limit is None else max(1, round(limit * n / total_train))  # noqa: E731
        train_rows = _spaced(np.flatnonzero(~data.held_out), share(int((~data.held_out).sum()), max_frames))
        held_rows = _spaced(np.flatnonzero(data.held_out), share(int((~data.held_out).sum()), held_out_frames))
        frames = _decode(data, key, np.concatenate([train_rows, held_rows]), size, progress)  # one pass per video
        train.append(frames[: len(train_rows)])
        held.append(frames[len(train_rows) :])
        sources.append(f"{data.root} {key}: {len(train_rows)}/{len(held_rows)} train/held-out frames ({data.split_source})")
    return FrameSet(torch.cat(train), torch.cat(held), sources)
