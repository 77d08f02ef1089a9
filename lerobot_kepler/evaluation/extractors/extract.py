"""`extract`: every output of every extractor over all rows of a dataset, streamed and cached to disk.

Each dataset is decoded once, front to back (`data.frames.iter_frames`), and each distinct backbone runs
once per batch: features that share a backbone share its patch tokens. The state streams enter as the
paper's chunk packet where the dataset is a converted one (`_packet`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_kepler.data.datasets import ProbeDataset
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.packet import build_packet

from ..targets import is_converted
from .base import Extractor, backbone_key

PACKET_COLUMNS = (kf.STATE, kf.JOINT_VELOCITY, kf.EE_WINDOW, kf.EE_WINDOW_MASK, kf.SOURCE_TIMESTAMP_MS)


def dataset_fingerprint(data: ProbeDataset) -> str:
    info = (data.root / "meta" / "info.json").read_text()
    return hashlib.sha256(json.dumps([str(data.root.resolve()), info, len(data)]).encode()).hexdigest()[:16]


def _packet(data: ProbeDataset, rows: np.ndarray, device) -> dict | None:
    if not is_converted(data) or not all(c in data.columns for c in PACKET_COLUMNS):
        return None
    frame = {c: torch.as_tensor(data.columns[c][rows]) for c in PACKET_COLUMNS}
    packet = build_packet(frame, data.robot)
    return {k: v.to(device) for k, v in packet.items()}


def extract(data: ProbeDataset, extractors: list[Extractor], cache_dir: str | Path | None = None,
            batch_size: int = 32, device: str = "cpu") -> dict[str, np.ndarray]:
    """Every output of every extractor over all rows of `data` -> {name: [N, D] float32}.

    Frames are decoded once (`frames.iter_frames`); results are cached as
    <cache_dir>/<dataset fingerprint>/<extractor cache_key>.npz."""
    folder = Path(cache_dir) / dataset_fingerprint(data) if cache_dir else None
    result, todo = {}, []
    for ex in extractors:
        cached = folder / f"{ex.cache_key}.npz" if folder and ex.cache_key else None
        if cached and cached.is_file():
            with np.load(cached) as npz:  # stored by output position: names may differ between runs
                result.update({name: npz[f"out{i}"] for i, name in enumerate(ex.outputs)})
        else:
            todo.append((ex, cached))
    if not todo:
        return result
    if not data.video_keys:
        raise ValueError(f"{data.root}: dataset has no video feature to extract image features from")
    video_key = kf.IMAGE if kf.IMAGE in data.video_keys else data.video_keys[0]
    parts: dict[str, list] = {name: [] for ex, _ in todo for name in ex.outputs}
    order = []
    with tqdm(total=len(data), desc=f"features {data.name}", unit="frame") as bar:
        for rows, frames in iter_frames(data.root, video_key, data.episode_index, data.columns["timestamp"],
                                        batch_size=batch_size, fps=data.fps):
            images = torch.as_tensor(frames)
            packet = _packet(data, rows, device)
            tokens_by_backbone: dict[str, torch.Tensor] = {}
            for ex, _ in todo:
                tokens = None
                if ex.backbone is not None:
                    key = backbone_key(ex.backbone)
                    if key not in tokens_by_backbone:
                        tokens_by_backbone[key] = ex.backbone.to(device)(images.to(device))
                    tokens = tokens_by_backbone[key]
                with torch.no_grad():
                    for name, value in ex(tokens, images, packet).items():
                        parts[name].append(torch.as_tensor(value).float().cpu().numpy())
            order.append(rows)
            bar.update(len(rows))
    inverse = np.argsort(np.concatenate(order))
    for ex, cached in todo:
        arrays = {name: np.concatenate(parts[name])[inverse] for name in ex.outputs}
        result.update(arrays)
        if cached:
            cached.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cached, **{f"out{i}": arrays[name] for i, name in enumerate(ex.outputs)})
    return result
