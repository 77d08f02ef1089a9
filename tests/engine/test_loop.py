"""The epoch runner both trainers share: loss terms stay on the device between reads, the log has the
epoch means, and a run resumed from its mid-epoch checkpoint ends where an uninterrupted one does."""

from __future__ import annotations

import json

import torch
from accelerate import Accelerator

from lerobot_kepler.engine.checkpoint import load_checkpoint
from lerobot_kepler.engine.loop import LOG_EVERY, EpochRunner, new_state

STEPS = 25


def toy_run(out, epochs=2, checkpoint_every=None, stop_after=None):
    torch.manual_seed(0)
    module = torch.nn.Linear(3, 1)
    optimizer = torch.optim.SGD(module.parameters(), lr=0.1)
    accelerator = Accelerator(cpu=True)
    reads = []
    reduce = accelerator.reduce
    accelerator.reduce = lambda tensor, reduction: reads.append(tensor.shape) or reduce(tensor, reduction=reduction)
    x = torch.linspace(-1, 1, 3 * STEPS * epochs).view(epochs, STEPS, 1, 3)

    def batches(epoch, start):
        for i in range(start, STEPS):
            if stop_after is not None and epoch * STEPS + i == stop_after:
                raise KeyboardInterrupt  # a kill between two steps
            yield x[epoch, i]

    def step(batch, global_step):
        loss = module(batch).pow(2).mean()
        loss.backward()
        optimizer.step()
        optimizer.zero_grad()
        return {"loss": loss, "half": loss / 2}, {"lr": 0.1}

    state = load_checkpoint(out, module, optimizer) or new_state({"toy": 1})
    runner = EpochRunner(accelerator, out, module, optimizer, epochs, STEPS, 1, "log.jsonl", "toy", checkpoint_every, progress=False)
    return runner.run(state, batches, step, lambda: {"w": module.weight.sum().item()}), module, reads


def test_terms_are_read_every_log_every_steps_and_at_epoch_ends_only(tmp_path):
    state, _, reads = toy_run(tmp_path, epochs=1)
    assert len(reads) == STEPS // LOG_EVERY + 1  # not once per step: a step never waits for the host
    entry = json.loads((tmp_path / "log.jsonl").read_text())
    assert entry["epoch"] == 1 and entry["step"] == STEPS and entry["lr"] == 0.1
    assert abs(entry["half"] - entry["loss"] / 2) < 1e-7  # epoch means of every term
    assert state["history"] == [entry]


def test_resume_from_a_mid_epoch_checkpoint_ends_where_an_uninterrupted_run_does(tmp_path):
    full_state, full, _ = toy_run(tmp_path / "full", checkpoint_every=5)
    try:
        toy_run(tmp_path / "killed", checkpoint_every=5, stop_after=STEPS + 12)
    except KeyboardInterrupt:
        pass
    probe = torch.nn.Linear(3, 1)
    assert load_checkpoint(tmp_path / "killed", probe, torch.optim.SGD(probe.parameters(), lr=1))["global_step"] == STEPS + 10
    resumed_state, resumed, _ = toy_run(tmp_path / "killed", checkpoint_every=5)
    torch.testing.assert_close(resumed.weight, full.weight, rtol=0, atol=0)
    assert [e["loss"] for e in resumed_state["history"]] == [e["loss"] for e in full_state["history"]]
