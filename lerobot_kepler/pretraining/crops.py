"""LeJEPA's multi-crop views of uint8 frames, with torchvision.transforms.v2.

Each view: RandomResizedCrop, then the photometric chain of LeJEPA's minimal reference implementation (colour jitter 0.8/0.8/0.8/0.2
with p 0.8, grayscale p 0.2, Gaussian blur (sigma 0.1-2) p 0.5, solarize p 0.2), optional flip,
then the backbone's ImageNet normalisation. The blur kernel scales with the view (the
reference: 7 px at 128 px).

Randomness is a function of (seed, epoch, frame) only: every frame's views are drawn under its own
seed, so a resumed run redraws the same views and a frame gets the same views whichever rank
holds it.
"""

from __future__ import annotations

import numpy as np
import torch
from torchvision.transforms import v2

from lerobot_kepler.model.backbone import IMAGENET_MEAN, IMAGENET_STD


def _view_transform(size: int, scale: tuple[float, float], hflip: float) -> v2.Compose:
    kernel = max(3, int(round(size * 7 / 128)) | 1)
    return v2.Compose([
        v2.RandomResizedCrop(size, scale=scale, antialias=True),
        v2.RandomApply([v2.ColorJitter(0.8, 0.8, 0.8, 0.2)], p=0.8),
        v2.RandomGrayscale(p=0.2),
        v2.RandomApply([v2.GaussianBlur(kernel_size=kernel, sigma=(0.1, 2.0))], p=0.5),
        v2.RandomApply([v2.RandomSolarize(threshold=128)], p=0.2),
        v2.RandomHorizontalFlip(p=hflip),
        v2.ToDtype(torch.float32, scale=True),
        v2.Normalize(mean=list(IMAGENET_MEAN), std=list(IMAGENET_STD)),
    ])


def frame_seeds(seed: int, epoch: int, num_frames: int) -> np.ndarray:
    """[num_frames] int64 augmentation seeds of one epoch."""
    return np.random.default_rng([seed, epoch, 0x5EED]).integers(0, 2**62, size=num_frames)


class MultiCrop:
    """uint8 frames [B, 3, H, W] + seeds [B] -> (global views [G, B, 3, S, S], local views [L, B, 3, s, s])."""

    def __init__(self, image_size: int, local_size: int, num_global: int, num_local: int,
                 global_scale: tuple[float, float], local_scale: tuple[float, float], hflip: float = 0.0):
        self.num_global, self.num_local = num_global, num_local
        self.global_view = _view_transform(image_size, global_scale, hflip)
        self.local_view = _view_transform(local_size, local_scale, hflip)

    def __call__(self, frames: torch.Tensor, seeds) -> tuple[torch.Tensor, torch.Tensor | None]:
        global_views, local_views = [], []
        for frame, seed in zip(frames, seeds):
            with torch.random.fork_rng(devices=[]):  # torchvision draws from the global generator
                torch.manual_seed(int(seed))
                global_views.append(torch.stack([self.global_view(frame) for _ in range(self.num_global)]))
                if self.num_local:
                    local_views.append(torch.stack([self.local_view(frame) for _ in range(self.num_local)]))
        local = torch.stack(local_views, 1) if local_views else None
        return torch.stack(global_views, 1), local
