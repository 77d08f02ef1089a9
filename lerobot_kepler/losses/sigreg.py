"""SIGReg: LeJEPA's sliced Epps-Pulley test of "the embeddings are N(0, I)" as a differentiable penalty.

Per random unit direction a the batch is projected to scalars z_n = a^T x_n and compared with a
standard normal through its characteristic function (Epps-Pulley):

    EP(a) = N * ∫ |phi_hat(t) - exp(-t^2/2)|^2 w(t) dt,   phi_hat(t) = mean_n exp(i t z_n),

with w(t) = exp(-t^2/2) as in every LeJEPA reference implementation (the paper's text writes
exp(-t^2)). Written with real numbers, |.|^2 = (mean cos(t z) - exp(-t^2/2))^2 + (mean sin(t z))^2.
The integral runs on t in linspace(0, 3, 17) with trapezoid weights doubled by symmetry (the
integrand is even). SIGReg = mean of EP over the slices.

Anchors: exact N(0, I) samples give about sqrt(2 pi) - sqrt(2 pi / 3) ~ 1.06 (the O(1/N) bias of
phi_hat times N), collapsed samples give O(N).

Under torch.distributed the per-rank sums of cos/sin and the sample counts are all-reduced before
the error is formed, so the value is that of one process holding the global batch. The all-reduce
is the autograd-aware one (its backward sums the gradients of all ranks), which together with
DDP's gradient averaging gives exactly the single-process gradient.
"""

from __future__ import annotations

import math

import torch
import torch.distributed as dist
from torch import nn
from torch.distributed.nn.functional import all_reduce as differentiable_all_reduce


def _distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def global_count(local: int, device: torch.device | str = "cpu") -> int:
    """Number of samples summed over ranks (the local number outside torch.distributed)."""
    if not _distributed():
        return int(local)
    count = torch.tensor([float(local)], device=device)
    dist.all_reduce(count)
    return int(count.item())


def random_slices(dim: int, num_slices: int, step: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """[dim, num_slices] Gaussian directions of unit length, a function of `step` only, so every
    rank draws the same ones and a resumed run redraws the same ones."""
    generator = torch.Generator(device="cpu").manual_seed(int(step))
    directions = torch.randn(dim, num_slices, generator=generator)
    return (directions / directions.norm(dim=0, keepdim=True)).to(device)


class SlicedEppsPulley(nn.Module):
    """SIGReg over a batch of embeddings x [N, D] -> scalar.

    `valid` [N] bool selects the rows that take part (others are ignored, e.g. robots without a
    force sensor); `step` seeds the slice directions (redrawn every step, identical on all ranks).
    """

    def __init__(self, num_slices: int = 256, t_max: float = 3.0, num_points: int = 17):
        super().__init__()
        self.num_slices = num_slices
        t = torch.linspace(0.0, t_max, num_points)
        dt = t_max / (num_points - 1)
        trapezoid = torch.full((num_points,), 2 * dt)  # doubled: the integrand is even in t
        trapezoid[0] = trapezoid[-1] = dt
        self.register_buffer("t", t, persistent=False)
        self.register_buffer("weights", trapezoid * torch.exp(-t.square() / 2), persistent=False)
        self.register_buffer("target_cf", torch.exp(-t.square() / 2), persistent=False)

    def forward(self, x: torch.Tensor, step: int, valid: torch.Tensor | None = None) -> torch.Tensor:
        if x.ndim != 2:
            raise ValueError(f"SIGReg expects embeddings [N, D], got shape {tuple(x.shape)}")
        # fp32 even inside a bf16 autocast region (the trainer's step): cos/sin of t * a^T x up to t = 3
        # would carry bf16's rounding of the projection, and the statistic is a difference of near-equal terms.
        with torch.autocast(x.device.type, enabled=False):
            return self._statistic(x.float(), step, valid)

    def _statistic(self, x: torch.Tensor, step: int, valid: torch.Tensor | None) -> torch.Tensor:
        if valid is not None:
            x = x[valid]
        directions = random_slices(x.shape[1], self.num_slices, step, x.device)
        tz = (x @ directions)[..., None] * self.t  # [N, S, T]
        cos_sum, sin_sum = tz.cos().sum(0), tz.sin().sum(0)  # [S, T]
        n = torch.tensor(float(x.shape[0]), device=x.device)
        if _distributed():
            cos_sum = differentiable_all_reduce(cos_sum)
            sin_sum = differentiable_all_reduce(sin_sum)
            dist.all_reduce(n)
        if n.item() == 0:
            raise ValueError("SIGReg needs at least one sample in the (global) batch")
        error = (cos_sum / n - self.target_cf).square() + (sin_sum / n).square()  # [S, T]
        return (error @ self.weights * n).mean()


GAUSSIAN_EXPECTATION = math.sqrt(2 * math.pi) - math.sqrt(2 * math.pi / 3)  # ~1.06, the N(0, I) anchor
