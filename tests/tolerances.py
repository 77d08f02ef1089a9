"""Tolerances of the numerical-equality tests, each derived from the arithmetic of its comparison.

A tolerance here is a bound, not one machine's observed difference: a test passes on every CPU kind
(AMX, AVX-512-BF16, AVX2), whose kernels sum in different orders, because every order is within it.
tests/test_tolerances.py fails on a tolerance written as a bare number anywhere else in tests/.

The model (Higham, "Accuracy and Stability of Numerical Algorithms", 2nd ed., 2002, §2.2): each
floating-point operation returns its exact result times (1 + d), |d| <= u, the unit roundoff of its
dtype, u = eps / 2 (round to nearest): 2^-24 for float32, 2^-53 for float64, 2^-8 for bfloat16,
2^-11 for float16. A chain of n such factors stays within gamma_n = n u / (1 - n u) (Lemma 3.1).
The rounding bounds below are worst cases over summation orders, so they also cover two orders compared;
`sampling` is the one statistical tolerance, for checks of random draws.
"""

from __future__ import annotations

import math

import numpy as np
import torch

# Standard errors a statistical check allows: a normal deviate beyond 6 sigma has probability 2e-9,
# so a suite of a few hundred such checks fails by chance less than once in a million runs.
SIGMAS = 6.0
# Accuracy of the elementary functions, in ulps of the result: torch's SLEEF kernels are 1.0 or 3.5 ulp,
# glibc's float32 and float64 sin/cos/exp/log/atan2 at most 2, numpy's SIMD float32 kernels 1.5 at most.
ELEMENTARY_ULPS = 4


def unit_roundoff(dtype) -> float:
    """u = eps / 2 of a torch or numpy floating dtype: the largest relative error of one rounding."""
    if isinstance(dtype, torch.dtype):
        return torch.finfo(dtype).eps / 2
    return float(np.finfo(dtype).eps) / 2


def gamma(n: int, dtype) -> float:
    """gamma_n = n u / (1 - n u) (Higham, Lemma 3.1): the relative error of n successive roundings."""
    nu = n * unit_roundoff(dtype)
    if nu >= 1:
        raise ValueError(f"{n} roundings of {dtype} bound nothing (n u = {nu:.2f} >= 1)")
    return nu / (1 - nu)


def summed(n: int, magnitude, dtype):
    """|fl(x_1 + ... + x_n) - (x_1 + ... + x_n)| <= gamma_(n-1) * sum |x_i|, in any order (Higham (4.4));
    a dot product of length n has gamma_n * sum |x_i y_i| (Higham (3.5)), which this also covers.
    `magnitude` is sum |x_i| (a float or an array of them); two orders of the sum differ by at most
    twice this (use `reordered`)."""
    return gamma(n, dtype) * magnitude


def reordered(n: int, magnitude, dtype):
    """Two evaluations of the same sum or dot product of n terms in different orders (other kernels,
    thread counts, batch splits): each is within `summed` of the exact value, so they differ by twice it."""
    return 2 * summed(n, magnitude, dtype)


def rounded(magnitude, dtype, roundings: int = 1):
    """A value stored `roundings` times in `dtype` (a cast, a float16 cache, a bf16 kernel's output)
    moves by at most gamma_roundings * |value| (one rounding: u |value|)."""
    return gamma(roundings, dtype) * magnitude


def network(magnitude, stages: int, terms: int, dtype=torch.float32):
    """The outputs of one network evaluated twice with other kernels, batch compositions or thread counts,
    which sum in other orders. First order (Higham §3.5, products of matrices): each of its `stages` matrix
    products sums at most `terms` products in float32 (the accumulator of every CPU kernel, bf16 ones
    included; `reordered`) and rounds its result to `dtype` (u in each evaluation; int8 kernels: half a step of
    a batch's absmax / 127). The stages are normalised (a LayerNorm before each product, residual sums,
    softmax weights, a mean over queries), so an error relative to one stage's scale reaches the output at that
    relative size. `magnitude`: the output's scale, its largest |value|."""
    rounding = 0.5 / 127 if dtype == torch.int8 else unit_roundoff(dtype)
    scale = float(magnitude.detach()) if torch.is_tensor(magnitude) else float(magnitude)
    return stages * (reordered(terms, 1.0, torch.float32) + 2 * rounding) * scale


def matrix_products(module: torch.nn.Module, keys: int) -> tuple[int, int]:
    """(stages, terms) of a path through `module` for `network`: its Linear and Conv layers, plus the two
    products of each attention (queries x keys over the head width, weights x values over `keys`), and the
    longest sum any of them takes (`keys` included)."""
    layers = [m for m in module.modules() if isinstance(m, (torch.nn.Linear, torch.nn.Conv2d))]
    attentions = sum(type(m).__name__ in ("Attention", "CrossAttention") for m in module.modules())
    terms = [m.in_features if isinstance(m, torch.nn.Linear) else m.weight[0].numel() for m in layers]
    return len(layers) + 2 * attentions, max([keys, *terms])


def backbone_outputs(magnitude, backbone):
    """`network` for a FrozenViTBackbone's tokens from pixels: its ViT in its precision (bf16 where native, say),
    with one more stage for the resize's taps."""
    dtype = {"bf16": torch.bfloat16, "int8": torch.int8}.get(backbone.precision, torch.float32)
    stages, terms = matrix_products(backbone.vit, backbone.num_tokens + backbone.vit.num_prefix_tokens)
    return network(magnitude, stages + 1, terms, dtype)


def encoder_outputs(magnitude, encoder, images: bool = True):
    """`network` for a KeplerEncoder's latents: its fuser in float32 over the context and its null key, after
    its backbone (`backbone_outputs`) when the latents are computed from `images`."""
    fuser = encoder.fuser
    context = encoder.backbone.num_tokens + fuser.config.motor_rows + fuser.config.ee_rows + fuser.config.scene_dim + 1
    bound = network(magnitude, *matrix_products(fuser, context))
    return bound + backbone_outputs(magnitude, encoder.backbone) if images else bound


def quantized(magnitude, levels: int = 127):
    """A value stored as a symmetric integer with the scale absmax / `levels` (int8: 127) moves by at most half
    a step, 0.5 * absmax / levels; `magnitude` is the absmax."""
    return 0.5 * magnitude / levels


def elementary(magnitude, dtype, calls: int = 1):
    """`calls` evaluations of elementary functions (sin, cos, atan2, exp, expm1, log1p, erf, tanh) on the
    paths of a comparison, each within ELEMENTARY_ULPS ulps (2u per ulp) of its exact result, first order:
    calls * ELEMENTARY_ULPS * 2u * magnitude, `magnitude` bounding |result| (or its error's scale)."""
    return calls * ELEMENTARY_ULPS * 2 * unit_roundoff(dtype) * magnitude


def rotation(dtype, magnitude=2.0):
    """Rotation-matrix and 6-D rotation entries (within [-2, 2]) computed two ways, from quaternions or 6-D
    rotations: fewer than 32 roundings on either side (a normalisation, products and sums of 4 terms;
    Gram-Schmidt's normalisations, projection and cross product), first order. `magnitude`: a larger scale
    of the values compared, if any."""
    return rounded(magnitude, dtype, roundings=64)


def decimals(places: int) -> float:
    """A number written with `places` decimals lies within half a unit of its last place of the one it writes."""
    return 0.5 * 10.0**-places


def adam_step(step: int, betas: tuple[float, float] = (0.9, 0.999)) -> float:
    """The largest |update| / lr of Adam / AdamW at step t (1-based), over every gradient history.

    update = m_hat / (sqrt(v_hat) + eps) with m_t = (1 - b1) sum_i b1^(t-i) g_i, v_t = (1 - b2) sum_i b2^(t-i) g_i^2
    and the bias corrections 1 - b^t. Cauchy-Schwarz on m_t, pairing b1^(t-i) = (b1 / sqrt b2)^(t-i) sqrt(b2)^(t-i):
        |m_t| <= (1 - b1) sqrt(sum_(k<t) (b1^2 / b2)^k) sqrt(v_t / (1 - b2)),
    so |update| <= (1 - b1) / (1 - b1^t) * sqrt((1 - b2^t) / (1 - b2)) * sqrt(sum_(k<t) (b1^2 / b2)^k),
    with equality for g_i growing like (b2 / b1)^i (eps only lowers it). Step 1 gives exactly 1 (the update is
    g / |g|); at the default betas the bound rises to 7.3 (the often quoted (1 - b1) / sqrt(1 - b2) = 3.2
    holds for a single non-zero gradient only)."""
    b1, b2 = betas
    geometric = sum((b1 * b1 / b2) ** k for k in range(step))
    return (1 - b1) / (1 - b1**step) * math.sqrt((1 - b2**step) / (1 - b2)) * math.sqrt(geometric)


def adam_drift(lr: float, steps: int, betas: tuple[float, float] = (0.9, 0.999)) -> float:
    """The most that `steps` Adam / AdamW steps of learning rate `lr` can move one weight: sum_t lr * adam_step(t).
    (AdamW's decoupled decay multiplies a weight by 1 - lr * wd < 1 each step: it shrinks a difference
    between two runs, never grows it.) Two runs from the same start part by at most twice this."""
    return sum(lr * adam_step(t, betas) for t in range(1, steps + 1))


def sampling(sd, n: int, sigmas: float = SIGMAS):
    """A statistic whose sampling error has standard deviation sd / sqrt(n) (a mean of n draws; for
    another statistic pass its own sd and n = 1): `sigmas` standard errors."""
    return sigmas * sd / math.sqrt(n)
