"""The image input contract of the encoder, in one place (`KeplerEncoder.encode_images`, the backbone).

- a torch tensor or a numpy array;
- [B, 3, H, W] or [B, H, W, 3] is a batch; a 3-D array is ONE image, [3, H, W] or [H, W, 3]
  (never a stack of grayscale frames);
- a shape that reads both ways (axis 1 and the last axis both 3: [B, 3, 3, 3], [B, 3, W, 3]; one image
  [3, H, 3]) is read channel-first, [B, 3, H, W]: the rule is fixed, never guessed from the pixels;
- with `patch` given (the backbone's patch side), an image smaller than one patch on either side is an
  error: resized up to the backbone's input it would hold no more than a few pixels' worth of content;
- uint8 is 0..255; float must lie in [0, 1] (anything else is an error: pass uint8 or divide by
  255, never a guess); other integer types are refused for the same reason;
- non-finite pixels are an error;
- an empty batch [0, ...] is allowed (the caller returns an empty result).
"""

from __future__ import annotations

import numpy as np
import torch


def as_image_batch(images, patch: int | None = None) -> torch.Tensor:
    """Images as above -> float32 [B, 3, H, W] in [0, 1]; a ValueError that says what to pass otherwise."""
    if isinstance(images, np.ndarray):
        images = torch.from_numpy(np.ascontiguousarray(images))
    if not isinstance(images, torch.Tensor):
        raise TypeError(f"images must be a torch tensor or numpy array, got {type(images).__name__}")
    shape = tuple(images.shape)
    if images.ndim == 3:  # one image
        images = images[None]
    if images.ndim != 4:
        raise ValueError(f"images must be [B, 3, H, W] or [B, H, W, 3] (or one [3, H, W] / [H, W, 3] image), got shape {shape}")
    if images.shape[1] != 3 and images.shape[-1] == 3:  # channel-first wins a tie (module docstring)
        images = images.permute(0, 3, 1, 2)
    if images.shape[1] != 3:
        raise ValueError(f"images need 3 colour channels (channel-first or channel-last), got shape {shape}")
    if patch is not None and images.shape[0] and min(images.shape[-2:]) < patch:
        raise ValueError(f"images of {images.shape[-2]}x{images.shape[-1]} px (shape {shape}, read as [B, 3, H, W]) are "
                         f"smaller than one {patch}x{patch} patch of the backbone; pass frames at least {patch} px on each side")
    if images.dtype == torch.uint8:
        return images.float() / 255.0
    if not images.is_floating_point():
        raise ValueError(f"images of dtype {images.dtype}: pass uint8 (0..255) or float in [0, 1]")
    pixels = images.float()
    if images.numel() == 0:
        return pixels
    if not torch.isfinite(pixels).all():
        raise ValueError(f"images hold {int((~torch.isfinite(pixels)).sum())} non-finite (NaN or inf) pixels")
    low, high = float(pixels.min()), float(pixels.max())
    if low < 0.0 or high > 1.0:
        raise ValueError(f"float images must lie in [0, 1], got values in [{low:.4g}, {high:.4g}]: "
                         "pass uint8 (0..255) or divide by 255")
    return pixels
