"""Training checkpoints for exact resume: model + EMA + heads, AdamW state, loop counters (safetensors + JSON).

A checkpoint is written to a temporary folder and swapped in by rename, so a kill at any moment
leaves either the previous or the new checkpoint. Its size is checked against the free space first, and
a disk that fills up anyway is an error naming the file (the previous checkpoint stays in place). Nothing else is needed for exact resume: the data
order is a function of (seed, epoch), SIGReg's slices of the step, and the EMA momentum of the step.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from lerobot_kepler.data.outputs import check_space, naming

CHECKPOINT_DIR = "checkpoint"
MODEL_FILE = "objective.safetensors"
OPTIMIZER_FILE = "optimizer.safetensors"
STATE_FILE = "trainer_state.json"
PRETRAINED_DIR = "pretrained_model"
LOG_FILE = "train_log.jsonl"
START_OVER = "pass --no-resume to start over (or use another --out)"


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
    model = {k: v.detach().cpu().contiguous() for k, v in objective.state_dict().items()}
    tensors, meta = _flatten_optimizer(optimizer.state_dict())
    # the old checkpoint stays until the new one is complete: both must fit at once
    check_space(final.parent, sum(t.numel() * t.element_size() for t in [*model.values(), *tensors.values()]),
                f"a checkpoint ({len(model) + len(tensors)} tensors)")
    tmp.mkdir(parents=True)
    with naming(tmp / MODEL_FILE):
        save_file(model, str(tmp / MODEL_FILE))
    with naming(tmp / OPTIMIZER_FILE):
        save_file(tensors, str(tmp / OPTIMIZER_FILE))
    with naming(tmp / STATE_FILE):
        (tmp / STATE_FILE).write_text(json.dumps({**trainer_state, "optimizer": meta}, indent=2, sort_keys=True))
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def save_checkpoint_synced(accelerator, out_dir: Path, module: torch.nn.Module, optimizer: torch.optim.Optimizer,
                           trainer_state: dict) -> None:
    """`save_checkpoint` on the main process, every rank waiting for it (so no rank reads a half-written one)."""
    if accelerator.is_main_process:
        save_checkpoint(out_dir, module, optimizer, trainer_state)
    accelerator.wait_for_everyone()


def _checkpoint_folder(out_dir: Path) -> Path | None:
    """The folder to resume from: checkpoint/, or checkpoint.old/ when a kill fell between the two
    renames of `save_checkpoint`; None when there is none. A checkpoint/ that lacks a file is damaged."""
    folder = Path(out_dir) / CHECKPOINT_DIR
    if not folder.exists():
        old = folder.with_name(CHECKPOINT_DIR + ".old")
        return old if (old / STATE_FILE).is_file() else None
    for name in (STATE_FILE, MODEL_FILE, OPTIMIZER_FILE):
        if not (folder / name).is_file():
            raise ValueError(f"{folder / name}: missing, so this checkpoint is incomplete; {START_OVER}")
    return folder


def _read_state(folder: Path) -> dict:
    path = folder / STATE_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: damaged checkpoint state ({err}); {START_OVER}") from err


def _read_tensors(path: Path, header_only: bool = False) -> dict[str, torch.Tensor] | None:
    """The tensors of a checkpoint file (or, cheaply, just its header): a truncated or garbled file is a
    ValueError naming it."""
    try:
        if header_only:
            with safe_open(str(path), framework="pt"):
                return None
        return load_file(str(path))
    except Exception as err:  # safetensors raises its own SafetensorError
        raise ValueError(f"{path}: damaged checkpoint file ({type(err).__name__}: {err}); {START_OVER}") from err


def load_checkpoint(out_dir: Path, objective: torch.nn.Module, optimizer: torch.optim.Optimizer) -> dict | None:
    """Restore a checkpoint of `out_dir` in place; returns its trainer state, or None if there is none.
    A damaged or incomplete checkpoint is a ValueError naming the file, never a silent restart."""
    folder = _checkpoint_folder(out_dir)
    if folder is None:
        return None
    state = _read_state(folder)
    model, optim = _read_tensors(folder / MODEL_FILE), _read_tensors(folder / OPTIMIZER_FILE)
    try:
        objective.load_state_dict(model)
        optimizer.load_state_dict(_unflatten_optimizer(optim, state.pop("optimizer")))
    except (ValueError, KeyError, RuntimeError) as err:
        raise ValueError(f"{folder}: cannot resume from this checkpoint ({err}); {START_OVER}") from err
    return state


def check_out(out_dir: Path, fingerprint: dict, resume: bool, overwrite: bool) -> None:
    """Before any work: refuse a run that would lose finished work in `out_dir`.

    - resuming: the checkpoint must be complete and readable, and made by the same training config;
    - a finished `pretrained_model/` is only ever rewritten by the run that made it (resumed from its
      checkpoint), unless `overwrite`, which removes it and its train_log.jsonl first."""
    out = Path(out_dir)
    folder = _checkpoint_folder(out) if resume else None
    state = _read_state(folder) if folder is not None else None
    for name in (MODEL_FILE, OPTIMIZER_FILE) if folder is not None else ():
        _read_tensors(folder / name, header_only=True)
    if state is not None and state.get("fingerprint") != fingerprint:
        raise ValueError(f"{folder / STATE_FILE}: made by another training config; use another --out, or --no-resume to start over")
    pretrained = out / PRETRAINED_DIR
    if not pretrained.exists() or state is not None:
        return
    if not overwrite:
        raise FileExistsError(f"{pretrained}: holds a finished encoder and this run would not resume the checkpoint that made it "
                              "(it would write a newly trained one over it); use another --out, or --overwrite to replace it")
    shutil.rmtree(pretrained, ignore_errors=True)  # every process of a multi-process run gets here
    (out / LOG_FILE).unlink(missing_ok=True)


def resume_point(out_dir: str | Path) -> str:
    """Where a rerun of an interrupted run in `out_dir` picks up, for the one-line Ctrl-C message."""
    try:
        folder = _checkpoint_folder(Path(out_dir))
        state = _read_state(folder) if folder is not None else None
    except ValueError:
        return ""
    if state is None:
        return "(no checkpoint yet: training starts over, finished cache shards are kept)"
    return f"from epoch {state['epoch'] + 1}, step {state['step_in_epoch']} ({folder})"
