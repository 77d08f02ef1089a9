"""Latents of an unfinished run, kept on disk so that a killed `kepler-encode-dataset` resumes.

The work folder holds `run.json` (what the latents were computed from) and one safetensors part per
encoded batch, `rows` [K] int64 + `latent` [K, d] float32 (+ the token export's columns [K, ...] float32,
under their feature names, where the run writes them), named by its first row: the batches of all
ranks of a launch are disjoint, so their parts never share a name. A part is written to a temporary name
and renamed, so a kill leaves whole parts only, and a resumed run encodes just the rows no part holds.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from lerobot_kepler.data.outputs import naming

RUN_FILE = "run.json"
PART_GLOB = "part-*.safetensors"


class LatentStore:
    def __init__(self, folder: Path, num_rows: int):
        self.folder = Path(folder)
        self.num_rows = num_rows
        self._parts = len(list(self.folder.glob(PART_GLOB))) if self.folder.is_dir() else 0

    def open(self, run: dict, discard: bool) -> bool:
        """Start or resume a run described by `run`; returns True when earlier parts are reused.

        An unfinished run from other inputs is an error unless `discard` (then it is deleted)."""
        run_file = self.folder / RUN_FILE
        if run_file.is_file():
            previous = json.loads(run_file.read_text())
            if previous == run:
                return self._parts > 0
            if not discard:
                changed = sorted(k for k in set(run) | set(previous) if run.get(k) != previous.get(k))
                raise ValueError(f"{self.folder}: holds an unfinished run with other {changed}; "
                                 "rerun with its arguments to resume, or pass --overwrite to discard it")
        if self.folder.exists():
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)
        run_file.write_text(json.dumps(run, indent=2, sort_keys=True) + "\n")
        self._parts = 0
        return False

    def write(self, rows: np.ndarray, latent: torch.Tensor, columns: dict[str, torch.Tensor] | None = None) -> None:
        """Persist one batch: rows [K] into the dataset's row order, latent [K, d], other columns [K, ...]."""
        path = self.folder / f"part-{int(rows[0]):012d}.safetensors"
        tmp = path.with_suffix(".tmp")
        values = {"latent": latent, **(columns or {})}
        with naming(tmp):  # a full disk names the part, and the parts before it stay whole
            save_file({"rows": torch.as_tensor(rows, dtype=torch.int64),
                       **{k: v.detach().float().cpu().contiguous() for k, v in values.items()}}, str(tmp))
        os.replace(tmp, path)
        self._parts += 1

    def done(self) -> np.ndarray:
        """[N] bool: rows some part already holds."""
        mask = np.zeros(self.num_rows, dtype=bool)
        for part in self.folder.glob(PART_GLOB):
            mask[load_file(str(part))["rows"].numpy()] = True
        return mask

    def latents(self) -> np.ndarray:
        """All rows' latents [N, d] float32 in row order; raises if a row is missing."""
        return self.columns()["latent"]

    def columns(self) -> dict[str, np.ndarray]:
        """Every stored column over all rows, [N, ...] float32 in row order ("latent" and any others written
        beside it); raises if a row is missing."""
        parts = [load_file(str(p)) for p in sorted(self.folder.glob(PART_GLOB))]
        rows = np.concatenate([p["rows"].numpy() for p in parts])
        if len(np.unique(rows)) != self.num_rows:
            raise ValueError(f"{self.folder}: latents cover {len(np.unique(rows))} of {self.num_rows} rows")
        out = {}
        for name in (k for k in parts[0] if k != "rows"):
            values = np.concatenate([p[name].numpy() for p in parts])
            out[name] = np.empty((self.num_rows, *values.shape[1:]), dtype=np.float32)
            out[name][rows] = values
        return out
