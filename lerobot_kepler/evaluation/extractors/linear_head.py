"""The "pretrained ViT + finetuned linear head" baseline (paper, "Baselines" item 3).

The frozen backbone's mean-pooled patch tokens go through a trained Dv -> 256 linear projection,
trained on train-split frames with the vision-only LeJEPA objective (losses/lejepa.py, shared with
the backbone pretrainer): multi-crop views of one frame are embedded, every view predicts the mean
embedding of the frame's global views, and SIGReg keeps the embeddings spread.

Because the head is linear on pooled tokens and the backbone is frozen, each frame's crops are
drawn once and their pooled tokens cached; the head then trains for many epochs on that cache.
Weights are stored as safetensors {"weight": [256, Dv], "bias": [256]}.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm.auto import tqdm

from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.losses.sigreg import SlicedEppsPulley
from lerobot_kepler.losses.lejepa import GLOBAL_SCALE, GLOBAL_VIEWS, LOCAL_SCALE, LOCAL_VIEWS, lejepa_terms

from lerobot_kepler.data.datasets import ProbeDataset
from lerobot_kepler.data.frames import iter_frames

from .base import Extractor, backbone_key

HEAD_DIM = 256


class LinearHeadFeature(Extractor):
    """Pooled patch tokens through a trained projection -> [B, 256]."""

    def __init__(self, backbone: FrozenViTBackbone, weights: str | Path, name: str = "linhead"):
        path = Path(weights)
        try:
            state = load_file(str(path))
        except (OSError, ValueError) as err:
            raise ValueError(f"{path}: cannot read linear-head weights ({err})") from err
        if set(state) != {"weight", "bias"} or state["weight"].shape[1] != backbone.vision_dim:
            raise ValueError(f"{path}: expected weight [D, {backbone.vision_dim}] and bias [D], got {sorted(state)}")
        self.backbone, self.outputs = backbone, (name,)
        self.weight, self.bias = state["weight"].float(), state["bias"].float()
        self.cache_key = f"linhead-{backbone_key(backbone)[:12]}-{path.stat().st_size}-{path.stat().st_mtime_ns}"

    def __call__(self, tokens, images, packet):
        return {self.outputs[0]: tokens.mean(1) @ self.weight.T.to(tokens) + self.bias.to(tokens)}


def _random_crop(image: torch.Tensor, scale: tuple[float, float], gen: torch.Generator) -> torch.Tensor:
    """[3, H, W] -> a crop covering `scale` of the area (aspect 3/4..4/3), resized by the backbone."""
    _, h, w = image.shape
    area = float(torch.empty(1).uniform_(*scale, generator=gen)) * h * w
    aspect = float(torch.empty(1).uniform_(np.log(3 / 4), np.log(4 / 3), generator=gen).exp())
    ch = int(min(h, max(8, round((area / aspect) ** 0.5))))
    cw = int(min(w, max(8, round((area * aspect) ** 0.5))))
    top = int(torch.randint(0, h - ch + 1, (1,), generator=gen))
    left = int(torch.randint(0, w - cw + 1, (1,), generator=gen))
    return image[:, top : top + ch, left : left + cw]


@torch.no_grad()
def crop_tokens(data: ProbeDataset, backbone: FrozenViTBackbone, video_key: str, seed: int = 0,
                max_frames: int | None = None) -> torch.Tensor:
    """Pooled backbone tokens of GLOBAL_VIEWS + LOCAL_VIEWS crops of each train frame -> [N, V, Dv]."""
    gen = torch.Generator().manual_seed(seed)
    train = ~data.held_out
    rows = np.flatnonzero(train)[:max_frames] if max_frames else np.flatnonzero(train)
    keep = np.zeros(len(data), bool)
    keep[rows] = True
    views = []
    for _, frames in tqdm(iter_frames(data.root, video_key, data.episode_index[keep], data.columns["timestamp"][keep],
                                      batch_size=16, fps=data.fps), desc=f"linear-head crops {data.name}"):
        for image in torch.as_tensor(frames).permute(0, 3, 1, 2):
            crops = [_random_crop(image, GLOBAL_SCALE, gen) for _ in range(GLOBAL_VIEWS)]
            crops += [_random_crop(image, LOCAL_SCALE, gen) for _ in range(LOCAL_VIEWS)]
            views.append(torch.stack([backbone(c[None]).mean(1)[0] for c in crops]))
    return torch.stack(views)


def train_linear_head(views: torch.Tensor, out: str | Path, dim: int = HEAD_DIM, epochs: int = 100,
                      lr: float = 1e-3, batch_size: int = 256, seed: int = 0) -> Path:
    """Train the projection on cached crop tokens [N, V, Dv] (first GLOBAL_VIEWS are global) and save it."""
    torch.manual_seed(seed)
    head = nn.Linear(views.shape[-1], dim)
    sigreg = SlicedEppsPulley()
    opt = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(seed)
    step = 0
    for _ in tqdm(range(epochs), desc="linear head"):
        for batch in torch.randperm(len(views), generator=gen).split(batch_size):
            z = head(views[batch])  # [B, V, dim]
            loss = lejepa_terms(z.transpose(0, 1), GLOBAL_VIEWS, sigreg, step)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({"weight": head.weight.detach().contiguous(), "bias": head.bias.detach().contiguous()}, str(path))
    return path
