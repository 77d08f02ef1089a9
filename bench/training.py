"""Training throughput on cached tokens: the batched objective vs. the plain reference, side by side.

Paper sizes: 196 vision tokens of width 768 (ViT-B/16), d=256, M=8 queries, L=2 blocks, 8 heads;
batch 64 on CPU. Both objectives start from the same weights and must give the same loss values.
A step is forward + backward + AdamW + EMA update. FLOPs per step come from
torch.utils.flop_counter and are set against this machine's measured fp32 matmul rate.
"""

from __future__ import annotations

import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from lerobot_kepler.configuration_kepler import KeplerConfig
from lerobot_kepler.fuser import KeplerFuser
from lerobot_kepler.training.objective import KeplerObjective, ObjectiveConfig
from lerobot_kepler.training.reference import ReferenceObjective

BATCH = 64
TIMED_STEPS = 3


def _batch(b: int) -> dict:
    g = torch.Generator().manual_seed(0)
    ee_mask = torch.ones(b, 13, dtype=torch.bool)
    ee_mask[: b // 4] = False  # a quarter of the batch from a robot without a force sensor
    motor_mask = torch.ones(b, 8, 3, dtype=torch.bool)
    motor_mask[:, 6] = False  # 6-DOF rows
    return dict(vision_tokens=torch.randn(b, 196, 768, generator=g), motor=torch.randn(b, 1, 8, 3, generator=g),
                motor_mask=motor_mask, ee=torch.randn(b, 13, 15, generator=g), ee_mask=ee_mask)


def _step(objective, optimizer, batch, step) -> dict:
    terms = objective(batch, step)
    terms["loss"].backward()
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    objective.update_target(step + 1, 1000)
    return terms


def _flops(objective, batch) -> int:
    with FlopCounterMode(display=False) as counter:
        objective(batch, 0)["loss"].backward()
    objective.zero_grad(set_to_none=True)
    return counter.get_total_flops()


def matmul_gflops(n: int = 1024, repeats: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    tic = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - tic) / 1e9


def run() -> dict:
    torch.manual_seed(0)
    fast = KeplerObjective(KeplerFuser(KeplerConfig(vision_dim=768)), ObjectiveConfig())
    ref = ReferenceObjective(fast)
    batch = _batch(BATCH)
    first_fast, first_ref = fast(batch, 0), ref(batch, 0)
    for k in first_fast:
        assert torch.allclose(first_fast[k], first_ref[k], rtol=1e-4, atol=1e-5), (k, first_fast[k], first_ref[k])
    flops = {"fast": _flops(fast, batch), "reference": _flops(ref, batch)}
    optimizers = {name: torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=1e-3, weight_decay=1e-4)
                  for name, m in (("fast", fast), ("reference", ref))}
    models = {"fast": fast, "reference": ref}
    times = {"fast": [], "reference": []}
    rate_before = matmul_gflops()
    for step in range(TIMED_STEPS + 1):  # interleaved, first round is warm-up
        for name in ("fast", "reference"):
            tic = time.perf_counter()
            _step(models[name], optimizers[name], batch, step)
            if step:
                times[name].append(time.perf_counter() - tic)
    rate = (rate_before + matmul_gflops()) / 2
    step_s = {k: statistics.median(v) for k, v in times.items()}
    return {
        "sizes": {"batch": BATCH, "vision_tokens": 196, "vision_dim": 768, "dim": 256, "queries": 8, "depth": 2, "heads": 8},
        "loss_first_step": {k: v.item() for k, v in first_fast.items()},
        "losses_match_reference": True,
        "step_s": step_s,
        "samples_per_s": {k: BATCH / v for k, v in step_s.items()},
        "speedup": step_s["reference"] / step_s["fast"],
        "gflop_per_step": {k: v / 1e9 for k, v in flops.items()},
        "matmul_gflops_measured": rate,
        "fraction_of_matmul_rate": {k: flops[k] / step_s[k] / 1e9 / rate for k in flops},
        "threads": torch.get_num_threads(),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
