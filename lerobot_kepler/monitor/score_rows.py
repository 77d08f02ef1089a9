"""Score the rows of a dataset: frames decoded once, backbone once per frame, any number of state variants.

The camera frame is the same for a valid row and its corrupted copies, so patch tokens are computed
once per row and every state variant (valid, out-of-range, scene-swapped) is scored against them.
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_kepler.spec import features as kf
from lerobot_kepler.data.datasets import ProbeDataset
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.monitor.state_columns import packets
from lerobot_kepler.monitor.surprise import SCORES, SurpriseMonitor


def video_key(data: ProbeDataset) -> str:
    if not data.video_keys:
        raise ValueError(f"{data.root}: dataset has no camera (video feature) to score against")
    return kf.IMAGE if kf.IMAGE in data.video_keys else data.video_keys[0]


@torch.no_grad()
def score_rows(monitors: SurpriseMonitor | dict[str, SurpriseMonitor], data: ProbeDataset, rows: np.ndarray,
               variants: dict[str, dict[str, np.ndarray]], batch_size: int = 32, progress: bool = True) -> dict:
    """`variants`: name -> state columns for `rows` (row i of each array belongs to rows[i]).

    One monitor: returns variant -> {score: [len(rows)] float64} in the order of `rows`; a dict of
    monitors: monitor name -> that. Monitors sharing one backbone module share its forward pass."""
    single = isinstance(monitors, SurpriseMonitor)
    named = {"": monitors} if single else monitors
    out = {m: {name: {s: np.full(len(rows), np.nan) for s in SCORES} for name in variants} for m in named}
    if len(rows):
        frames = iter_frames(data.root, video_key(data), data.episode_index[rows], data.columns["timestamp"][rows],
                             batch_size=batch_size, fps=data.fps)
        with tqdm(total=len(rows), desc=f"monitor {data.name}", unit="frame", disable=not progress) as bar:
            for local, images in frames:
                tokens = {}
                for m, monitor in named.items():
                    backbone = monitor.encoder.backbone
                    if id(backbone) not in tokens:
                        tokens[id(backbone)] = backbone(torch.as_tensor(images).to(monitor.device))
                    for name, columns in variants.items():
                        packet = {k: v.to(monitor.device) for k, v in packets(columns, local, data.robot).items()}
                        for s, values in monitor.score({"vision_tokens": tokens[id(backbone)], **packet}).items():
                            out[m][name][s][local] = values
                bar.update(len(local))
    return out[""] if single else out
