"""Training throughput on cached tokens: the trainer's step vs. the plain reference, side by side.

Paper sizes: batch 256, 196 vision tokens of width 768 (ViT-B/16), d=256, M=8 queries, L=2 blocks,
8 heads. A step is forward + backward + AdamW + EMA update.
- fast: `engine.step.train_step`, exactly the trainer's step: shared context projection, all
  hide-variants in one SDPA call, bf16 autocast where native (`backbone.resolve_precision`), fused
  AdamW, vision tokens in the step's dtype as the loader delivers them.
- fast_fp32: the same step in fp32 (what bf16 contributes).
- reference: `training.reference`, nn.MultiheadAttention and one full forward per latent and per EMA
  target, fp32, plain AdamW.
All start from the same weights. Checked before timing: fast in fp32 gives the reference's loss terms
(rtol 1e-4), and the fast step's precision gives the fp32 step's within `step.BF16_LOSS_RTOL`.
Timed rounds interleave the three (the first round is warm-up), at torch's default thread count and
then fast vs reference again on 1 thread: on a shared machine a parallel region waits for a free core
for every thread, which costs a step of many small ops (fast) more than one of few large ones. FLOPs
per step come from torch.utils.flop_counter, set against the measured matmul rate at each precision.
"""

from __future__ import annotations

import statistics
import time

import torch

from bench import hardware
from torch.utils.flop_counter import FlopCounterMode

from lerobot_kepler.model.backbone import resolve_precision
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.fuser import KeplerFuser
from lerobot_kepler.training.objective import KeplerObjective, ObjectiveConfig
from lerobot_kepler.training.reference import ReferenceObjective
from lerobot_kepler.engine.step import BF16_LOSS_RTOL, autocast, make_optimizer, token_dtype, train_step

BATCH = 256
TIMED_STEPS = 3
SIZES = {"batch": BATCH, "vision_tokens": 196, "vision_dim": 768, "dim": 256, "queries": 8, "depth": 2, "heads": 8}


def _batch(b: int) -> dict:
    g = torch.Generator().manual_seed(0)
    ee_mask = torch.ones(b, 13, dtype=torch.bool)
    ee_mask[: b // 4] = False  # a quarter of the batch from a robot without a force sensor
    motor_mask = torch.ones(b, 8, 3, dtype=torch.bool)
    motor_mask[:, 6] = False  # 6-DOF rows
    return dict(vision_tokens=torch.randn(b, 196, 768, generator=g), motor=torch.randn(b, 1, 8, 3, generator=g),
                motor_mask=motor_mask, ee=torch.randn(b, 13, 15, generator=g), ee_mask=ee_mask)


def _in_dtype(batch: dict, precision: str) -> dict:
    return {**batch, "vision_tokens": batch["vision_tokens"].to(token_dtype(precision))}


@torch.no_grad()
def _terms(objective, batch, precision: str) -> dict[str, float]:
    with autocast("cpu", precision):
        return {k: v.item() for k, v in objective(_in_dtype(batch, precision), 0).items()}


def _flops(objective, batch, precision: str) -> int:
    with FlopCounterMode(display=False) as counter, autocast("cpu", precision):
        objective(_in_dtype(batch, precision), 0)["loss"].backward()
    objective.zero_grad(set_to_none=True)
    return counter.get_total_flops()


def small_op_ms(repeats: int = 200) -> float:
    """Milliseconds of one [256, 256] copy: ~0.01 on an idle core; with every core busy, each of a
    multi-threaded op's parallel regions waits for a time slice (several ms)."""
    a = torch.randn(256, 256)
    b = torch.empty_like(a)
    b.copy_(a)
    tic = time.perf_counter()
    for _ in range(repeats):
        b.copy_(a)
    return (time.perf_counter() - tic) / repeats * 1e3


def _timed(steps: dict, optimizers: dict, batches: dict) -> tuple[dict, dict]:
    """Wall and process-CPU seconds of TIMED_STEPS steps of each, interleaved (the first round is warm-up)."""
    wall, cpu = {name: [] for name in steps}, {name: [] for name in steps}
    for step in range(TIMED_STEPS + 1):
        for name, (model, p) in steps.items():
            tic, tic_cpu = time.perf_counter(), time.process_time()
            train_step(model, optimizers[name], batches[name], step, p)
            model.update_target(step + 1, 1000)
            if step:
                wall[name].append(time.perf_counter() - tic)
                cpu[name].append(time.process_time() - tic_cpu)
    return wall, cpu


def run() -> dict:
    torch.manual_seed(0)
    precision = resolve_precision("auto")
    fast = KeplerObjective(KeplerFuser(KeplerEncoderConfig(vision_dim=768)), ObjectiveConfig())
    fast_fp32, ref = KeplerObjective(KeplerFuser(fast.fuser.config), fast.config), ReferenceObjective(fast)
    fast_fp32.load_state_dict(fast.state_dict())
    batch = _batch(BATCH)
    terms = {"fp32": _terms(fast, batch, "fp32"), "reference": _terms(ref, batch, "fp32"), precision: _terms(fast, batch, precision)}
    for k, v in terms["fp32"].items():
        assert abs(v - terms["reference"][k]) <= 1e-4 * abs(v) + 1e-5, (k, v, terms["reference"][k])
    rel_diff = {k: abs(terms[precision][k] - v) / abs(v) for k, v in terms["fp32"].items()}
    assert max(rel_diff.values()) <= BF16_LOSS_RTOL, rel_diff

    steps = {"fast": (fast, precision), "fast_fp32": (fast_fp32, "fp32"), "reference": (ref, "fp32")}
    flops = {name: _flops(m, batch, p) for name, (m, p) in steps.items()}
    optimizers = {name: make_optimizer([p for p in m.parameters() if p.requires_grad], 1e-3, 1e-4) for name, (m, _) in steps.items()}
    optimizers["reference"] = torch.optim.AdamW([p for p in ref.parameters() if p.requires_grad], lr=1e-3, weight_decay=1e-4)
    batches = {name: _in_dtype(batch, p) for name, (_, p) in steps.items()}  # the loader delivers the step's dtype
    dtypes = {p: torch.bfloat16 if p == "bf16" else torch.float32 for p in {precision, "fp32"}}
    rate_before = {p: hardware.gemm_gflops(dt) for p, dt in dtypes.items()}
    small_op = {"default_threads": small_op_ms()}
    times, cpu_times = _timed(steps, optimizers, batches)
    rate = {p: (rate_before[p] + hardware.gemm_gflops(dt)) / 2 for p, dt in dtypes.items()}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        one = {name: steps[name] for name in ("fast", "reference")}
        one_thread = {k: statistics.median(v) for k, v in _timed(one, optimizers, batches)[0].items()}
        small_op["one_thread"] = small_op_ms()
    finally:
        torch.set_num_threads(threads)
    step_s = {k: statistics.median(v) for k, v in times.items()}
    samples_per_s = {k: BATCH / v for k, v in step_s.items()}
    speedup = step_s["reference"] / step_s["fast"]
    worst = max(rel_diff, key=rel_diff.get)
    return {
        "figures": [
            {"what": f"training step samples/s at batch {BATCH} (196x768 tokens, d=256), trainer's step ({precision}) "
                     "vs plain nn.MultiheadAttention reference (fp32)",
             "figure": round(samples_per_s["fast"], 1), "reference": round(samples_per_s["reference"], 1), "ratio": round(speedup, 2)},
            {"what": f"training loss terms, {precision} step vs fp32 step on the same weights and batch (worst rel. diff: {worst})",
             "figure": round(terms[precision][worst], 5), "reference": round(terms["fp32"][worst], 5),
             "ratio": f"{rel_diff[worst]:.1e} (tol {BF16_LOSS_RTOL:.0e})"},
            {"what": "trainer's step as a fraction of the measured GEMM peak in its precision (reference: the fp32 reference step's)",
             "figure": round(flops["fast"] / step_s["fast"] / 1e9 / rate[precision], 3),
             "reference": round(flops["reference"] / step_s["reference"] / 1e9 / rate["fp32"], 3), "ratio": None},
            {"what": f"the same step samples/s on 1 thread (on a shared machine each of the {threads} threads' parallel "
                     "regions waits for a core: many small ops pay more than a few large ones)",
             "figure": round(BATCH / one_thread["fast"], 1), "reference": round(BATCH / one_thread["reference"], 1),
             "ratio": round(one_thread["reference"] / one_thread["fast"], 2)},
        ],
        "sizes": SIZES,
        "precision": precision,
        "loss_first_step": terms,
        "loss_rel_diff_vs_fp32": rel_diff,
        "loss_rtol": BF16_LOSS_RTOL,
        "losses_match_reference": True,
        "step_s": step_s,
        "step_s_all": times,
        # process CPU seconds per step: less sensitive than wall time to other jobs on a shared machine
        "step_cpu_s": {k: statistics.median(v) for k, v in cpu_times.items()},
        "speedup_cpu_time": statistics.median(cpu_times["reference"]) / statistics.median(cpu_times["fast"]),
        "samples_per_s": samples_per_s,
        "speedup": speedup,
        "speedup_fp32_step": step_s["reference"] / step_s["fast_fp32"],
        "target_speedup": 7.0,
        "gflop_per_step": {k: v / 1e9 for k, v in flops.items()},
        "matmul_gflops_measured": rate,
        "fraction_of_matmul_rate": {k: flops[k] / step_s[k] / 1e9 / rate[p] for k, (_, p) in steps.items()},
        "threads": threads,
        "small_op_ms": small_op,  # the contention probe (small_op_ms), before the default-thread and the 1-thread timing
        "step_s_one_thread": one_thread,
        "speedup_one_thread": one_thread["reference"] / one_thread["fast"],
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
