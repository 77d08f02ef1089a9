"""EMA target encoder: a slow copy of the online parameters, updated after each optimizer step.

target <- m * target + (1 - m) * online, with the momentum m raised from 0.996 to 1.0 over training
(I-JEPA: linear per iteration; DINO / stable-pretraining: cosine). Targets are read under no_grad,
which is the stop-gradient sg[.] of eq. (2).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn


def momentum_at(step: int, total_steps: int, start: float = 0.996, end: float = 1.0, schedule: str = "cosine") -> float:
    """EMA momentum at `step` of `total_steps` ("cosine": DINO, stable-pretraining; "linear": I-JEPA)."""
    progress = min(max(step / max(total_steps, 1), 0.0), 1.0)
    if schedule == "cosine":
        return end - (end - start) * (math.cos(math.pi * progress) + 1) / 2
    if schedule == "linear":
        return start + (end - start) * progress
    raise ValueError(f"unknown EMA schedule {schedule!r}; use 'cosine' or 'linear'")


def make_target(online: nn.Module) -> nn.Module:
    """A frozen deep copy of `online` to serve as the EMA target."""
    target = copy.deepcopy(online)
    target.requires_grad_(False)
    return target


@torch.no_grad()
def ema_update(target: nn.Module, online: nn.Module, momentum: float) -> None:
    """target <- momentum * target + (1 - momentum) * online, parameter by parameter; buffers copied."""
    for t, o in zip(target.parameters(), online.parameters(), strict=True):
        t.lerp_(o.detach(), 1.0 - momentum)
    for t, o in zip(target.buffers(), online.buffers(), strict=True):
        t.copy_(o)
