"""End-to-end training on the synthetic converted corpus: learning vs. a control, exact resume, DDP."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from lerobot_kepler.data.datasets import find_datasets
from lerobot_kepler.metrics import r2_score, ridge_probe
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.engine.checkpoint import CHECKPOINT_DIR, MODEL_FILE, STATE_FILE
from lerobot_kepler.training.data import CachedRows, epoch_order
from lerobot_kepler.training.objective import KeplerObjective
from lerobot_kepler.engine.step import make_optimizer
from lerobot_kepler.training.trainer import _train_rows, train

from .. import tolerances as tol

pytestmark = pytest.mark.slow
NAMES = [f"rh20t_cfg{i}" for i in range(1, 8)]


def _weights(run_dir):
    return load_file(str(run_dir / "pretrained_model" / "model.safetensors"))


def _z_v_probe_r2(pretrained, rows: CachedRows) -> float:
    """Ridge probe (alpha 10) of held-out joint sin/cos from z_v, fit on train rows."""
    encoder = KeplerEncoder.from_pretrained(pretrained)
    with torch.no_grad():
        z_v = encoder.encode({"vision_tokens": rows.batch(np.arange(len(rows)))["vision_tokens"]}, hide=("m", "e")).numpy()
    target = rows.fields["motor"][:, 0, :6, :2].reshape(len(rows), -1)
    train_rows, held_out = rows.select(held_out=False), rows.select(held_out=True)
    probe = ridge_probe().fit(z_v[train_rows], target[train_rows])
    return r2_score(target[held_out], probe.predict(z_v[held_out]))


def test_loss_falls_and_trained_z_v_probes_motor_state_better_than_untrained(reference_run, train_config, tiny_cache, tmp_path):
    log = [json.loads(line) for line in (reference_run / "train_log.jsonl").read_text().splitlines()]
    assert len(log) == train_config(tmp_path).epochs
    assert log[-1]["loss"] < log[0]["loss"]
    expected_terms = {f"{kind}_{k}" for kind in ("pred", "sigreg") for k in "vme"} | {"sigreg_z", "loss", "rankme_z_v_heldout"}
    assert expected_terms <= set(log[0])
    untrained = train(train_config(tmp_path / "untrained", epochs=0))
    rows = CachedRows(tiny_cache, NAMES)
    assert _z_v_probe_r2(reference_run / "pretrained_model", rows) > _z_v_probe_r2(untrained, rows)


def test_resume_after_a_kill_reaches_the_same_weights(reference_run, train_config, converted_root, tiny_cache, tmp_path):
    out = tmp_path / "killed"
    cfg = train_config(out)
    cmd = [sys.executable, "-m", "lerobot_kepler.training.cli", "--dataset", str(converted_root), "--out", str(out),
           "--cache", str(tiny_cache), "--tiny", "--epochs", str(cfg.epochs), "--batch-size", str(cfg.batch_size),
           "--checkpoint-every", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    state_file = out / CHECKPOINT_DIR / STATE_FILE
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if state_file.is_file() and json.loads(state_file.read_text())["global_step"] >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "training ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = json.loads(state_file.read_text())["global_step"]
    assert not (out / "pretrained_model").exists()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)
    assert killed_at < json.loads(state_file.read_text())["global_step"]
    expected, resumed = _weights(reference_run), _weights(out)
    assert expected.keys() == resumed.keys()
    for k in expected:  # the checkpoint holds the exact state: the resumed steps are the same computation
        torch.testing.assert_close(resumed[k], expected[k], rtol=0, atol=0, msg=k)
    assert load_file(str(out / CHECKPOINT_DIR / MODEL_FILE)).keys() >= {f"target_fuser.{k[len('fuser.'):]}" for k in expected if k.startswith("fuser.")}


# Rank-script preamble: every optimizer step, the gradients AdamW is about to apply (DDP's all-reduced
# ones), saved per rank when `train` returns (`_save_steps()`).
_KEEP_STEPS = """
import os
import torch
from safetensors.torch import save_file
from torch.optim.optimizer import register_optimizer_step_pre_hook

STEPS = []
def _keep(optimizer, args, kwargs):
    if isinstance(optimizer, torch.optim.AdamW):  # the optimizer itself, not accelerate's wrapper around it
        params = [p for group in optimizer.param_groups for p in group["params"]]
        STEPS.append({str(i): p.grad.detach().clone() for i, p in enumerate(params) if p.grad is not None})
register_optimizer_step_pre_hook(_keep)

def _save_steps():
    save_file({f"{t}/{i}": g for t, grads in enumerate(STEPS) for i, g in grads.items()},
              os.path.join(OUT, f"grads{os.environ['RANK']}.safetensors"))
"""


def _rank_gradients(ranks) -> list[dict[str, torch.Tensor]]:
    """The per-step gradients the two ranks applied, [{param index: grad}]; the ranks' are the same bits
    (an all-reduce leaves one result on every rank)."""
    saved = [load_file(str(ranks / f"grads{r}.safetensors")) for r in (0, 1)]
    assert saved[0].keys() == saved[1].keys()
    differ = [k for k in saved[0] if not torch.equal(saved[0][k], saved[1][k])]
    assert not differ, f"the ranks applied other gradients at step/parameter {differ[:3]}"
    steps: list[dict[str, torch.Tensor]] = [{} for _ in range(1 + max(int(k.split("/")[0]) for k in saved[0]))]
    for key, grad in saved[0].items():
        step, index = key.split("/")
        steps[int(step)][index] = grad
    return steps


def _replay_on_one_process(cfg, cache, ranks_grads, world=2) -> tuple[dict, dict, list[float], int]:
    """The two-rank run's training, one step at a time on one process, checked at every step.

    As `train` does it (seeded initialisation, the epochs' global batches, fused AdamW, the EMA target), each
    step computes the one-process gradient of the global batch at the weights the ranks had, compares it
    with the ranks' all-reduced gradient, then applies the ranks' gradient. The replayed weights are then
    the ranks' weights bit for bit (AdamW and the EMA update are elementwise; one thread as on each rank),
    while every step's gradient is checked against one process: Adam's normalisation, which turns a
    rounding-sized gradient into a full step, never enters the comparison.

    The two gradients are one function of the same weights and batch, summed in other orders (per rank
    and across the all-reduce, here over the whole batch). Each gradient element is a sum over the B x N
    token rows of the global batch (the weight-gradient products; SIGReg's and the target moments' sums
    over B are shorter), reached through the per-sample sums of the forward and backward passes, fewer
    than B x N terms more. So n = 2 B N terms bound the rounding of the pair (`tolerances.reordered`),
    against the tensor's gradient norm; a DDP fault moves whole tensors by a share of their norm (a rank's
    half batch instead of the global one: 3-70%; gradients summed instead of averaged: 100%).
    Returns the fuser's weights at the start and at the end, the per-epoch mean losses (as the run logs them) and n."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(cfg.seed)
        encoder = KeplerEncoder(cfg.encoder_config())
        objective = KeplerObjective(encoder.fuser, cfg.objective).train()
        start = {f"fuser.{k}": v.clone() for k, v in encoder.fuser.state_dict().items()}
        names, params = zip(*[(name, p) for name, p in objective.named_parameters() if p.requires_grad])
        optimizer = make_optimizer(list(params), cfg.lr, cfg.weight_decay)
        rows = CachedRows(cache, [r.name for r in find_datasets(cfg.datasets)])
        train_rows = _train_rows(cfg, rows)
        batch_size = min(cfg.batch_size, len(train_rows) - len(train_rows) % world)
        steps_per_epoch = len(train_rows) // batch_size
        assert len(ranks_grads) == cfg.epochs * steps_per_epoch
        losses, step = [], 0
        for epoch in range(cfg.epochs):
            order, loss = epoch_order(train_rows, cfg.seed, epoch), 0.0
            for i in range(steps_per_epoch):
                batch = rows.batch(order[i * batch_size : (i + 1) * batch_size])
                terms = objective(batch, step)
                terms["loss"].backward()
                n = 2 * batch_size * (batch["vision_tokens"].shape[1] + batch["motor_mask"].shape[1] + batch["ee_mask"].shape[1] + 1)
                for index, (name, p) in enumerate(zip(names, params)):
                    ours, theirs = p.grad, ranks_grads[step].get(str(index))
                    assert (ours is None) == (theirs is None), (step, name)
                    if ours is not None:
                        error = (ours - theirs).norm().item()
                        assert error <= tol.reordered(n, ours.norm().item(), torch.float32), (step, name, error, ours.norm().item())
                    p.grad = theirs
                optimizer.step()
                optimizer.zero_grad(set_to_none=True)
                objective.update_target(step + 1, cfg.epochs * steps_per_epoch)
                loss, step = loss + terms["loss"].item(), step + 1
            losses.append(loss / steps_per_epoch)
        return start, {f"fuser.{k}": v for k, v in encoder.fuser.state_dict().items()}, losses, n
    finally:
        torch.set_num_threads(threads)


def _assert_trained_like_one_process(cfg, cache, out, ranks) -> None:
    """The ranks' saved weights are the replay's exactly, and their logged losses the one-process losses
    of the same weights: every loss term is a sum of non-negative terms, rounded within
    `tolerances.reordered` of the token rows and steps it sums. No weight moved further than the steps' AdamW
    updates can move it (`tolerances.adam_drift`) beside the decay's pull towards 0, |w| (1 - (1 - lr wd)^steps)."""
    grads = _rank_gradients(ranks)
    start, expected, losses, n = _replay_on_one_process(cfg, cache, grads)
    ddp = _weights(out)
    steps = len(grads)
    for k in expected:
        torch.testing.assert_close(ddp[k], expected[k], rtol=0, atol=0, msg=k)
        decay = start[k].abs() * (1 - (1 - cfg.lr * cfg.weight_decay) ** steps)
        moved = tol.adam_drift(cfg.lr, steps) + decay + tol.rounded(start[k].abs() + cfg.lr, torch.float32, roundings=3 * steps)
        assert ((ddp[k] - start[k]).abs() <= moved).all(), k
    logged = [json.loads(line)["loss"] for line in (out / "train_log.jsonl").read_text().splitlines()]
    np.testing.assert_allclose(logged, losses, atol=0, rtol=tol.reordered(n + len(grads), 1.0, torch.float32))


def test_two_processes_train_like_one_on_the_global_batch(train_config, converted_root, tiny_cache, tmp_path, run_two_ranks):
    """In fp32, where every step's gradient equals the one-process one up to summation order (in bf16 each
    process rounds its half-batch gradients to bf16 before the all-reduce, so the runs part by bf16 rounding,
    not by a DDP error)."""
    out = tmp_path / "ddp"
    cfg = train_config(out, precision="fp32")
    ranks = run_two_ranks(_KEEP_STEPS + f"""
from lerobot_kepler.training.trainer import TrainConfig, train
train(TrainConfig(datasets=[{str(converted_root)!r}], out={str(out)!r}, cache={str(tiny_cache)!r}, tiny=True,
                  epochs={cfg.epochs}, batch_size={cfg.batch_size}, progress=False, precision="fp32"))
_save_steps()
""", timeout=600)
    _assert_trained_like_one_process(cfg, tiny_cache, out, ranks)


def test_two_processes_cache_their_shares_of_the_shards_then_train_like_one(train_config, converted_root, tiny_cache, tmp_path,
                                                                            run_two_ranks):
    """No cache yet: both ranks fill shards (one dataset each here: one shard per dataset), the cache equals
    the one-process one, and training on it is one-process training (fp32, as the test above)."""
    datasets = [str(converted_root / n) for n in ("rh20t_cfg3", "rh20t_cfg6")]
    out = tmp_path / "ddp"
    cfg = train_config(out, datasets=datasets, cache=None, epochs=1, precision="fp32")
    logs = run_two_ranks(_KEEP_STEPS + f"""
import logging
logging.basicConfig(filename=os.path.join(OUT, f"rank{{os.environ['RANK']}}.log"), level=logging.INFO)
from lerobot_kepler.training.trainer import TrainConfig, train
train(TrainConfig(datasets={datasets!r}, out={str(out)!r}, tiny=True, epochs=1, batch_size={cfg.batch_size},
                  progress=False, precision="fp32"))
_save_steps()
""", timeout=600)
    for rank in (0, 1):
        written = re.findall(rf"task {rank} of 2 wrote (\d+) rows", (logs / f"rank{rank}.log").read_text())
        assert len(written) == 1 and int(written[0]) > 0, rank
    for name in ("rh20t_cfg3", "rh20t_cfg6"):
        shard = f"{name}/tokens-00000.npy"
        assert (out / "feature_cache" / shard).read_bytes() == (tiny_cache / shard).read_bytes(), name
    _assert_trained_like_one_process(cfg, out / "feature_cache", out, logs)


def test_auto_precision_is_fp32_for_tiny_runs_and_the_hardware_rule_otherwise():
    """bf16 autocast is slower than fp32 for the tiny fuser on CPU, so "auto" leaves tiny runs in fp32."""
    from lerobot_kepler.model.backbone import native_bf16, resolve_precision
    from lerobot_kepler.training.trainer import TrainConfig

    assert TrainConfig(datasets=["d"], out="o", tiny=True).step_precision() == "fp32"
    explicit = TrainConfig(datasets=["d"], out="o", tiny=True, precision="bf16")
    if native_bf16():
        assert explicit.step_precision() == "bf16"
    else:  # the one rule of resolve_precision: an explicit bf16 where it is not native is refused
        with pytest.raises(ValueError, match="not native"):
            explicit.step_precision()
    assert TrainConfig(datasets=["d"], out="o").step_precision() == resolve_precision("auto")
