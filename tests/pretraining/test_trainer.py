"""The pretraining loop: its per-epoch log, exact resume after SIGKILL, and finished output kept safe."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from safetensors.torch import load_file

from lerobot_kepler.pretraining import pretrain_backbone
from lerobot_kepler.pretraining.trainer import LOG_FILE, learning_rate
from lerobot_kepler.engine.checkpoint import CHECKPOINT_DIR, STATE_FILE

from .. import tolerances as tol
from .conftest import CLI_FLAGS, TEST_RUN


def _weights(folder):
    return load_file(str(folder / "model.safetensors"))


def test_log_has_every_loss_term_and_heldout_rankme_per_epoch(pretrained_dir):
    log = [json.loads(line) for line in (pretrained_dir / LOG_FILE).read_text().splitlines()]
    assert [e["epoch"] for e in log] == list(range(TEST_RUN["epochs"] + 1))  # epoch 0: the untrained start
    assert log[0]["rankme_heldout"] > 1
    # each step's loss is 0.95 invariance + 0.05 sigreg (a few roundings), and the epoch's means sum the steps'
    # non-negative terms in float32: both sides within gamma_(steps + 4) of their size
    mix = tol.reordered(log[1]["step"] + 4, 1.0, torch.float32)
    for entry in log[1:]:
        assert {"loss", "invariance", "sigreg", "lr", "rankme_heldout", "samples_per_s"} <= set(entry)
        assert entry["loss"] == pytest.approx(0.95 * entry["invariance"] + 0.05 * entry["sigreg"], rel=mix)
    assert log[-1]["sigreg"] < log[1]["sigreg"]


def test_schedule_warms_up_linearly_then_decays_to_zero():
    lrs = [learning_rate(s, total=100, warmup=10, peak=1.0) for s in range(101)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:]))
    assert lrs[55] == pytest.approx(0.5) and lrs[100] == 0.0  # cos(pi / 2) halves the peak; cos(pi) is -1 exactly


@pytest.mark.slow
def test_resume_after_sigkill_reaches_the_same_weights(pretrained_dir, converted_root, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "lerobot_kepler.pretraining.cli", "--dataset", str(converted_root), "--out", str(out),
           *CLI_FLAGS, "--checkpoint-every", "1"]
    env = dict(os.environ, OMP_NUM_THREADS=str(torch.get_num_threads()))  # the reference's float summation order
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=env)
    state_file = out / CHECKPOINT_DIR / STATE_FILE
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if state_file.is_file() and json.loads(state_file.read_text())["global_step"] >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "pretraining ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = json.loads(state_file.read_text())["global_step"]
    assert not (out / "model.safetensors").exists()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300, env=env)
    assert killed_at < json.loads(state_file.read_text())["global_step"]
    expected, resumed = _weights(pretrained_dir), _weights(out)
    assert expected.keys() == resumed.keys()
    for k in expected:  # the checkpoint holds the exact state, and the threads match: the same computation
        torch.testing.assert_close(resumed[k], expected[k], rtol=0, atol=0, msg=k)


def test_a_finished_backbone_is_not_replaced_without_overwrite(pretrained_dir, pretrain_config):
    before = (pretrained_dir / "model.safetensors").read_bytes()
    with pytest.raises(FileExistsError, match="--overwrite"):
        pretrain_backbone(pretrain_config(pretrained_dir))
    assert (pretrained_dir / "model.safetensors").read_bytes() == before
