"""Write the encoded dataset with LeRobot's own tooling (`dataset_tools.modify_features`).

modify_features copies the video files as they are (`shutil.copy`: byte-identical, nothing re-encoded),
the tasks and the episode metadata, and rewrites the data parquet files with the new column beside the
unchanged ones. It computes no stats for the new feature, so they are added here with LeRobot's
`compute_episode_stats` / `aggregate_stats`. Files LeRobot does not know (e.g. a converter's
meta/rh20t_episodes.parquet) are copied unchanged. The dataset is assembled inside the work folder and
renamed into place last, so `--out` never holds a half-written dataset.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats
from lerobot.datasets.dataset_tools import modify_features
from lerobot.datasets.io_utils import load_stats, write_stats

from lerobot_kepler.encode_dataset.plan import EncodePlan
from lerobot_kepler.latent_step import export_features

ENCODING_FILE = "meta/kepler_encoding.json"
_LEROBOT_OWNED = ("data", "videos", "meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes")


@contextmanager
def _quiet_codec_probe():
    """modify_features reopens its output with the default video backend; where torchcodec cannot load,
    LeRobot logs a whole traceback before falling back to PyAV. The fallback is fine; the noise is not."""
    probe = logging.getLogger("lerobot.utils.import_utils")
    level = probe.level
    probe.setLevel(logging.ERROR)
    try:
        yield
    finally:
        probe.setLevel(level)


def latent_spec(dim: int) -> dict:
    return {"dtype": "float32", "shape": (dim,), "names": None}


def column_specs(plan: EncodePlan, config) -> dict[str, dict]:
    """The feature spec of every column of `plan.columns`, from the encoder's `config`: the latent [d], then
    the token export's (`export_features`: tokens [M, d], patch grid [k*k, D_v])."""
    return {plan.feature: latent_spec(config.dim), **export_features(config, plan.tokens, plan.patch_grid)}


def _open(root: Path) -> LeRobotDataset:
    return LeRobotDataset(f"local/{root.name}", root=root, video_backend="pyav")


def assemble(plan: EncodePlan, columns: dict[str, tuple[np.ndarray, dict]], episode_index: np.ndarray, record: dict) -> Path:
    """Write the finished dataset to plan.out (replacing it only when plan.overwrite); returns plan.out.
    `columns`: feature name -> (values [N, *shape] in row order, feature spec), as modify_features takes them."""
    staging = plan.workdir / "dataset"
    for stale in (staging, plan.workdir / "without"):
        if stale.exists():  # a run killed while writing: the latents are kept, the copy is redone
            shutil.rmtree(stale)
    source = _open(plan.dataset)
    cameras = list(source.meta.video_keys) if plan.drop_cameras else []
    with _quiet_codec_probe():
        if plan.replaces:  # modify_features refuses to add a name that exists: drop it first
            source = modify_features(source, remove_features=list(plan.replaces), output_dir=plan.workdir / "without",
                                     repo_id=f"local/{plan.out.name}")
        modify_features(source, add_features=columns, remove_features=cameras or None,
                        output_dir=staging, repo_id=f"local/{plan.out.name}")
    _add_stats(staging, columns, episode_index)
    _copy_foreign_files(plan.dataset, staging)
    (staging / ENCODING_FILE).write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    _publish(staging, plan.out, plan.workdir)
    return plan.out


def _add_stats(root: Path, columns: dict[str, tuple[np.ndarray, dict]], episode_index: np.ndarray) -> None:
    """Stats of the new features, per episode then aggregated as LeRobot's writer does (a [M, d] column's
    are per channel, [d], as LeRobot gives every 2-D feature); others unchanged."""
    specs = {feature: spec for feature, (_, spec) in columns.items()}
    per_episode = [compute_episode_stats({feature: values[episode_index == ep] for feature, (values, _) in columns.items()}, specs)
                   for ep in np.unique(episode_index)]
    stats = load_stats(root) or {}
    stats.update(aggregate_stats(per_episode))
    write_stats(stats, root)


def _copy_foreign_files(source: Path, staging: Path) -> None:
    """Files of the source dataset outside LeRobot's layout (converter metadata, a README), byte for byte."""
    for path in sorted(source.rglob("*")):
        relative = path.relative_to(source).as_posix()
        owned = any(relative == part or relative.startswith(part + "/") for part in _LEROBOT_OWNED)
        if not path.is_file() or owned or relative == ENCODING_FILE:
            continue
        target = staging / relative
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)


def _publish(staging: Path, out: Path, workdir: Path) -> None:
    """Rename the staged dataset to `out`; an existing `out` (allowed by --overwrite) goes only after that."""
    out.parent.mkdir(parents=True, exist_ok=True)
    previous = workdir / "previous"
    if out.exists():
        os.replace(out, previous)
    os.replace(staging, out)
    shutil.rmtree(workdir)
