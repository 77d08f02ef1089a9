"""One resumable epoch runner for both trainers: the encoder's (`training.trainer`) and the backbone
pretraining's (`pretraining.trainer`).

It owns what the two loops share: the step and epoch counters in a JSON-able `state`, the progress bar,
the loss terms summed on the device (`DeviceSums`: a step never waits for the host; the terms are read
every LOG_EVERY steps, at checkpoints and at epoch ends), the per-epoch log line, and the checkpoint
after every epoch and every `checkpoint_every` steps, from which a killed run resumes exactly. Each
trainer supplies its batches and its step.

`state` keys: epoch, step_in_epoch, global_step, sums (loss-term sums of the epoch so far), last (the
step's latest scalars, e.g. lr or EMA momentum), history (one log entry per epoch), fingerprint.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import torch
from accelerate import Accelerator
from tqdm.auto import tqdm

from lerobot_kepler.engine.checkpoint import save_checkpoint_synced

logger = logging.getLogger(__name__)

LOG_EVERY = 10  # steps between reads of the loss terms (the loop's one host sync)


def new_state(fingerprint: dict, history: list | None = None) -> dict:
    """The state of a run that has not taken a step (`history` may hold an epoch-0 entry)."""
    return {"epoch": 0, "step_in_epoch": 0, "global_step": 0, "sums": {}, "last": {}, "history": history or [],
            "fingerprint": fingerprint}


class DeviceSums:
    """Sums of the steps' loss terms, kept on the device between reads so that a step needs no host sync."""

    def __init__(self):
        self.names, self.total, self.steps = [], None, 0

    def add(self, terms: dict[str, torch.Tensor]) -> None:
        self.names = sorted(terms)
        values = torch.stack([terms[k].detach().float() for k in self.names])
        self.total = values if self.total is None else self.total + values
        self.steps += 1

    def read(self, accelerator: Accelerator, into: dict) -> dict[str, float]:
        """Adds the sums (mean over processes) into `into` and restarts; returns the mean terms since the
        last read. The one host sync of the loop; every process must call it at the same steps."""
        if not self.steps:
            return {}
        values = dict(zip(self.names, accelerator.reduce(self.total, reduction="mean").tolist()))
        for k, v in values.items():
            into[k] = into.get(k, 0.0) + v
        means = {k: v / self.steps for k, v in values.items()}
        self.total, self.steps = None, 0
        return means


@dataclass
class EpochRunner:
    """Runs epochs `state["epoch"]` .. `epochs - 1` of `steps_per_epoch` steps each.

    batches(epoch, start): the epoch's batches from step `start` on (this process's share).
    step(batch, global_step) -> (loss terms {name: 0-d device tensor}, scalars {name: float}): one
        optimisation step; "loss" must be among the terms (the progress bar shows it).
    epoch_end() -> dict: extra log fields after the epoch's steps (held-out health, RankMe, ...).
    """

    accelerator: Accelerator
    out: Path
    module: torch.nn.Module  # what the checkpoint saves (unwrapped)
    optimizer: torch.optim.Optimizer
    epochs: int
    steps_per_epoch: int
    samples_per_step: int  # global batch, for samples/s
    log_file: str
    desc: str
    checkpoint_every: int | None = None
    progress: bool = True

    def run(self, state: dict, batches: Callable[[int, int], Iterable], step: Callable[[object, int], tuple[dict, dict]],
            epoch_end: Callable[[], dict]) -> dict:
        acc = self.accelerator
        state.setdefault("last", {})
        running = DeviceSums()
        bar = tqdm(total=self.epochs * self.steps_per_epoch, initial=state["global_step"], desc=self.desc, unit="step",
                   disable=not (self.progress and acc.is_main_process))
        while state["epoch"] < self.epochs:
            tic = time.perf_counter()
            for batch in batches(state["epoch"], state["step_in_epoch"]):
                terms, scalars = step(batch, state["global_step"])
                state["global_step"] += 1
                state["step_in_epoch"] += 1
                state["last"].update(scalars)
                running.add(terms)
                bar.update(1)
                checkpoint = (self.checkpoint_every and state["global_step"] % self.checkpoint_every == 0
                              and state["step_in_epoch"] < self.steps_per_epoch)
                if checkpoint or state["global_step"] % LOG_EVERY == 0:
                    bar.set_postfix(loss=f"{running.read(acc, state['sums'])['loss']:.3f}")
                if checkpoint:
                    save_checkpoint_synced(acc, self.out, self.module, self.optimizer, state)
            running.read(acc, state["sums"])
            samples_per_s = self.steps_per_epoch * self.samples_per_step / (time.perf_counter() - tic)  # before epoch_end
            entry = {"epoch": state["epoch"] + 1, "step": state["global_step"], **state["last"],
                     **{k: v / self.steps_per_epoch for k, v in state["sums"].items()},
                     **epoch_end(), "samples_per_s": samples_per_s}
            state["history"].append(entry)
            state.update(epoch=state["epoch"] + 1, step_in_epoch=0, sums={})
            save_checkpoint_synced(acc, self.out, self.module, self.optimizer, state)
            if acc.is_main_process:
                (self.out / self.log_file).write_text("".join(json.dumps(e) + "\n" for e in state["history"]))
                logger.info("epoch %d: %s", entry["epoch"], {k: round(v, 4) for k, v in entry.items() if isinstance(v, float)})
        bar.close()
        return state
