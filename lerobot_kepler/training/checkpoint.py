"""Training checkpoints for exact resume: model + EMA + heads, AdamW state, loop counters (safetensors + JSON).

A checkpoint is written to a temporary folder and swapped in by rename, so a kill at any moment
leaves either the previous or the new checkpoint. Nothing else is needed for exact resume: the data
order is a function of (seed, epoch), SIGReg's slices of the step, and the EMA momentum of the step.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

CHECKPOINT_DIR = "checkpoint"
MODEL_FILE = "objective.safetensors"
OPTIMIZER_FILE = "optimizer.safetensors"
STATE_FILE = "trainer_state.json"


def _flatten_optimizer(state: dict) -> tuple[dict[str, torch.Tensor], dict]:
    tensors, scalars = {}, {}
    for index, entry in state["state"].items():
        for name, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"{index}.{name}"] = value.detach().cpu().contiguous()
            else:
                scalars[f"{index}.{name}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for key, value in [*tensors.items(), *meta["scalars"].items()]:
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def save_checkpoint(out_dir: Path, objective: torch.nn.Module, optimizer: torch.optim.Optimizer, trainer_state: dict) -> Path:
    final = Path(out_dir) / CHECKPOINT_DIR
    tmp, old = final.with_name(CHECKPOINT_DIR + ".tmp"), final.with_name(CHECKPOINT_DIR + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.detach().cpu().contiguous() for k, v in objective.state_dict().items()}, str(tmp / MODEL_FILE))
    tensors, meta = _flatten_optimizer(optimizer.state_dict())
    save_file(tensors, str(tmp / OPTIMIZER_FILE))
    (tmp / STATE_FILE).write_text(json.dumps({**trainer_state, "optimizer": meta}, indent=2, sort_keys=True))
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def load_checkpoint(out_dir: Path, objective: torch.nn.Module, optimizer: torch.optim.Optimizer) -> dict | None:
    """Restore a checkpoint of `out_dir` in place; returns its trainer state, or None if there is none."""
    folder = Path(out_dir) / CHECKPOINT_DIR
    if not (folder / STATE_FILE).is_file():
        old = folder.with_name(CHECKPOINT_DIR + ".old")  # killed between the two renames
        if not (old / STATE_FILE).is_file():
            return None
        folder = old
    try:
        state = json.loads((folder / STATE_FILE).read_text())
        objective.load_state_dict(load_file(str(folder / MODEL_FILE)))
        optimizer.load_state_dict(_unflatten_optimizer(load_file(str(folder / OPTIMIZER_FILE)), state.pop("optimizer")))
    except (OSError, ValueError, KeyError, RuntimeError) as err:
        raise ValueError(f"{folder}: cannot resume from this checkpoint ({err}); delete it to start over") from err
    return state
