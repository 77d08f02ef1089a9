"""`pixels` / `pixels:S`: the raw-pixel floor every report shows (can any read-out reach the targets under
this split?): the frame area-averaged to S x S, RGB in [0, 1], flattened channel-major [B, 3*S*S]."""

from __future__ import annotations

import torch.nn.functional as nnf

from .base import Extractor

PIXELS_SIZE = 24


class RawPixels(Extractor):
    """The frame area-averaged to `size` x `size`, RGB in [0, 1], flattened channel-major [B, 3*size*size]."""

    def __init__(self, name: str = "pixels", size: int = PIXELS_SIZE):
        if size < 1:
            raise ValueError(f"pixels:{size}: the size must be >= 1")
        self.size, self.outputs = size, (name,)
        self.cache_key, self.label = f"pixels-{size}", f"raw pixels ({size}x{size})"

    def __call__(self, tokens, images, packet):
        x = images.permute(0, 3, 1, 2).float() / 255.0
        return {self.outputs[0]: nnf.interpolate(x, size=(self.size, self.size), mode="area").flatten(1)}
