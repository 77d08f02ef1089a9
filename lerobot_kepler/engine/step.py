"""One optimisation step: the precision rule and the update both trainers run (`training.trainer`,
`pretraining.trainer`), and the encoder objective's whole step (`train_step`), shared by its trainer and
bench/training.py (the bench times exactly what the trainer runs).

Precision follows the project's one rule, `backbone.resolve_precision`: "auto" is bf16 where the
hardware multiplies bf16 natively (CPU AMX / AVX512-BF16, CUDA compute capability >= 8.0), else fp32.
Under bf16 the step's forward runs in `torch.autocast`: the matrix multiplies (projections, attention,
FFN, heads) in bf16; parameters, gradients, AdamW state, the fuser's residual stream, SIGReg
(losses/sigreg.py keeps itself fp32) and the loss reductions stay fp32. The loader then hands over
the vision tokens already in bf16 (`token_dtype`), cast once from the fp16 cache, so the online and
the EMA projection do not each cast [B, N_v, D_v] again. bf16 loss terms agree with the fp32 step's
on the same weights and batch within BF16_LOSS_RTOL (tests/engine/test_step.py, bench/training.py).
"""

from __future__ import annotations

import contextlib

import torch

# Relative tolerance of a bf16 loss term against the fp32 step's value on the same weights and batch:
# about 2.5 bf16 ulps (2^-8 relative each) of the per-sample predictions and targets; measured at paper
# sizes (batch 256) in bench/training.py's loss_rel_diff.
BF16_LOSS_RTOL = 1e-2


def token_dtype(precision: str) -> torch.dtype:
    """The dtype the loader delivers vision tokens in for a step of `precision` ("bf16" or "fp32")."""
    return torch.bfloat16 if precision == "bf16" else torch.float32


def autocast(device: torch.device | str, precision: str) -> contextlib.AbstractContextManager:
    """bf16 autocast on `device`'s type for precision "bf16"; a no-op context for "fp32"."""
    if precision != "bf16":
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


def make_optimizer(params, lr: float, weight_decay: float) -> torch.optim.AdamW:
    """AdamW with the fused kernel (one kernel per parameter tensor and step, CPU and CUDA)."""
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, fused=True)


def update(optimizer: torch.optim.Optimizer, loss: torch.Tensor, backward=None) -> None:
    """Backward of `loss`, optimizer step, gradients dropped. `backward`: the loss's backward (accelerate's
    `accelerator.backward`); default `loss.backward()`."""
    (backward or torch.Tensor.backward)(loss)
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)


def train_step(model, optimizer, batch: dict, step: int, precision: str, backward=None) -> dict[str, torch.Tensor]:
    """Forward (under `autocast`), then `update`, for the encoder objective `model` (`forward(batch, step)`
    -> loss terms). Returns the terms, still on the device: reading them is a host sync, left to the caller.
    The caller then updates the EMA target (`objective.update_target`)."""
    with autocast(batch["vision_tokens"].device, precision):
        terms = model(batch, step)
    update(optimizer, terms["loss"], backward)
    return terms
