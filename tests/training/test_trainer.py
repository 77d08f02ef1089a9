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

from lerobot_kepler.metrics import r2_score, ridge_probe
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.engine.checkpoint import CHECKPOINT_DIR, MODEL_FILE, STATE_FILE
from lerobot_kepler.training.data import CachedRows
from lerobot_kepler.training.trainer import train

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
    for k in expected:
        assert torch.allclose(expected[k], resumed[k], atol=1e-6), k
    assert load_file(str(out / CHECKPOINT_DIR / MODEL_FILE)).keys() >= {f"target_fuser.{k[len('fuser.'):]}" for k in expected if k.startswith("fuser.")}


def test_two_processes_train_like_one_on_the_global_batch(train_config, converted_root, tiny_cache, tmp_path, run_two_ranks):
    """In fp32, where the equality is exact up to summation order (in bf16 each process rounds its half-batch
    gradients to bf16 before the all-reduce, so the runs part by bf16 rounding, not by a DDP error)."""
    out, reference_run = tmp_path / "ddp", tmp_path / "single"
    cfg = train_config(out, precision="fp32")
    train(train_config(reference_run, precision="fp32"))
    run_two_ranks(f"""
from lerobot_kepler.training.trainer import TrainConfig, train
train(TrainConfig(datasets=[{str(converted_root)!r}], out={str(out)!r}, cache={str(tiny_cache)!r}, tiny=True,
                  epochs={cfg.epochs}, batch_size={cfg.batch_size}, progress=False, precision="fp32"))
""", timeout=600)
    expected, ddp = _weights(reference_run), _weights(out)
    for k in expected:
        assert torch.allclose(expected[k], ddp[k], atol=1e-4, rtol=1e-3), k
    single = [json.loads(line)["loss"] for line in (reference_run / "train_log.jsonl").read_text().splitlines()]
    double = [json.loads(line)["loss"] for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert np.allclose(single, double, rtol=1e-4)


def test_two_processes_cache_their_shares_of_the_shards_then_train_like_one(train_config, converted_root, tiny_cache, tmp_path,
                                                                            run_two_ranks):
    """No cache yet: both ranks fill shards (one dataset each here: one shard per dataset), the cache equals
    the one-process one, and training on it gives the one-process weights (fp32, as the test above)."""
    datasets = [str(converted_root / n) for n in ("rh20t_cfg3", "rh20t_cfg6")]
    out, reference_run = tmp_path / "ddp", tmp_path / "single"
    cfg = train_config(out, datasets=datasets, cache=None, epochs=1, precision="fp32")
    train(train_config(reference_run, datasets=datasets, epochs=1, precision="fp32"))
    logs = run_two_ranks(f"""
import logging, os
logging.basicConfig(filename=os.path.join(OUT, f"rank{{os.environ['RANK']}}.log"), level=logging.INFO)
from lerobot_kepler.training.trainer import TrainConfig, train
train(TrainConfig(datasets={datasets!r}, out={str(out)!r}, tiny=True, epochs=1, batch_size={cfg.batch_size},
                  progress=False, precision="fp32"))
""", timeout=600)
    for rank in (0, 1):
        written = re.findall(rf"task {rank} of 2 wrote (\d+) rows", (logs / f"rank{rank}.log").read_text())
        assert len(written) == 1 and int(written[0]) > 0, rank
    for name in ("rh20t_cfg3", "rh20t_cfg6"):
        shard = f"{name}/tokens-00000.npy"
        assert (out / "feature_cache" / shard).read_bytes() == (tiny_cache / shard).read_bytes(), name
    expected, ddp = _weights(reference_run), _weights(out)
    for k in expected:
        assert torch.allclose(expected[k], ddp[k], atol=1e-4, rtol=1e-3), k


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
