"""The training step: bf16 autocast gives the fp32 step's loss terms within tolerance, and fused AdamW trains."""

from __future__ import annotations

import torch

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.fuser import KeplerFuser
from lerobot_kepler.training.objective import KeplerObjective, ObjectiveConfig
from lerobot_kepler.engine.step import BF16_LOSS_RTOL, autocast, make_optimizer, token_dtype, train_step


def _batch(b: int, n_v: int = 196, d_v: int = 768) -> dict:
    g = torch.Generator().manual_seed(0)
    ee_mask = torch.ones(b, 13, dtype=torch.bool)
    ee_mask[: b // 4] = False  # robots without a force sensor
    motor_mask = torch.ones(b, 8, 3, dtype=torch.bool)
    motor_mask[:, 6] = False
    return dict(vision_tokens=torch.randn(b, n_v, d_v, generator=g), motor=torch.randn(b, 1, 8, 3, generator=g),
                motor_mask=motor_mask, ee=torch.randn(b, 13, 15, generator=g), ee_mask=ee_mask)


def _objective(**config) -> KeplerObjective:
    torch.manual_seed(0)
    return KeplerObjective(KeplerFuser(KeplerEncoderConfig(**{"vision_dim": 768, **config})), ObjectiveConfig())  # default: paper sizes


@torch.no_grad()
def test_bf16_step_loss_terms_equal_the_fp32_step_within_tolerance():
    objective, batch = _objective(), _batch(32)
    fp32 = objective(batch, 0)
    bf16_batch = {**batch, "vision_tokens": batch["vision_tokens"].to(token_dtype("bf16"))}
    with autocast("cpu", "bf16"):
        ctx = objective.fuser.embed(bf16_batch["vision_tokens"], batch["motor"], batch["motor_mask"], batch["ee"], batch["ee_mask"])
        bf16 = objective(bf16_batch, 0)
    assert ctx.tokens.dtype == torch.bfloat16  # the step really ran in bf16
    assert fp32.keys() == bf16.keys()
    for k in fp32:
        assert bf16[k].dtype == torch.float32, k  # SIGReg and the reductions stay fp32
        torch.testing.assert_close(bf16[k], fp32[k], rtol=BF16_LOSS_RTOL, atol=0.0, msg=k)
    assert any(bf16[k] != fp32[k] for k in fp32)


def test_train_step_with_fused_adamw_lowers_the_loss_on_a_repeated_batch():
    objective, batch = _objective(vision_dim=32, dim=64), _batch(16, n_v=16, d_v=32)
    optimizer = make_optimizer([p for p in objective.parameters() if p.requires_grad], lr=1e-3, weight_decay=1e-4)
    assert optimizer.defaults["fused"]
    batch["vision_tokens"] = batch["vision_tokens"].to(token_dtype("bf16"))
    losses = []
    for step in range(4):
        terms = train_step(objective, optimizer, batch, step, "bf16")
        objective.update_target(step + 1, 100)
        losses.append(terms["loss"].item())
    assert losses[-1] < losses[0]
