"""Compute one latent per dataset row (and its token export, where asked), resumably: frames decoded once,
front to back, per video file.

Row order is the order of the rows in `data/*/*.parquet` (sorted file names), the order LeRobot's
`dataset_tools.modify_features` writes new per-frame values in.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from tqdm import tqdm

import lerobot_kepler
from lerobot_kepler.model import hub
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.data.shards import owned_shards, row_ranges
from lerobot_kepler.encode_dataset.plan import EncodePlan
from lerobot_kepler.encode_dataset.store import LatentStore
from lerobot_kepler.latent_step import exports_of, required_streams
from lerobot_kepler.spec.robots import get_robot

ROW_COLUMNS = ("index", "episode_index", "timestamp")


def data_files(root: Path) -> list[Path]:
    """The data parquet files in the order modify_features walks them."""
    return sorted((Path(root) / "data").glob("*/*.parquet"))


def read_columns(root: Path, keys, features: dict) -> dict[str, np.ndarray]:
    """Per-row columns [N, *shape] in row order (nested list columns flattened to the feature's shape)."""
    tables = [pq.read_table(path, columns=list(keys)) for path in data_files(root)]
    out = {}
    for key in keys:
        column = np.concatenate([_flat(t.column(key).combine_chunks()) for t in tables])
        shape = tuple(features[key]["shape"]) if key in features and key not in ROW_COLUMNS else ()
        out[key] = column.reshape(-1, *shape)
    return out


def _flat(array) -> np.ndarray:
    while hasattr(array, "flatten") and hasattr(array.type, "value_type"):
        array = array.flatten()
    return array.to_numpy(zero_copy_only=False)


def load_encoder(plan: EncodePlan):
    """(frozen KeplerEncoder on plan.device, provenance dict for meta/kepler_encoding.json)."""
    from lerobot_kepler.model.modeling_kepler import KeplerEncoder  # timm import only once the plan is good

    folder = hub.resolve_checkpoint(plan.encoder, revision=plan.revision)
    encoder = KeplerEncoder.from_pretrained(folder).to(plan.device).eval().requires_grad_(False)
    weights = folder / hub.WEIGHTS_NAME
    provenance = {
        "encoder": plan.encoder,
        "revision": plan.revision,
        # A hub download lives in .../snapshots/<commit>/: that commit is the revision actually used.
        "resolved_revision": folder.name if folder.parent.name == "snapshots" else None,
        "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
        "encoder_config": encoder.config.to_dict(),
    }
    return encoder, provenance


def compute_latents(plan: EncodePlan, encoder, store: LatentStore, features: dict, rank: int = 0, world: int = 1) -> None:
    """Encode the rows no part of `store` holds yet, of the shards of `plan.shard_rows` rows that task `rank`
    of `world` owns (data.shards); each batch is persisted as it is done. Batches are cut from a shard's
    full row list, never across a shard and never from the pending rows alone, so each row is encoded in the
    same batch by any number of ranks and after any resume: the latents equal the one-process ones."""
    robot = get_robot(plan.robot_type) if plan.latent != "z_v" else None
    streams = required_streams(robot) if robot else []
    columns = read_columns(plan.dataset, [*ROW_COLUMNS, *streams], features)
    done = store.done()
    shards = row_ranges(store.num_rows, plan.shard_rows)
    mine = [shards[i] for i in owned_shards(len(shards), rank, world)]
    todo = [np.arange(start, stop) for start, stop in mine if not done[start:stop].all()]
    total, left = sum(stop - start for start, stop in mine), int(sum((~done[t]).sum() for t in todo))
    if left < total:
        tqdm.write(f"resuming: {total - left} of {total} rows already encoded", file=sys.stderr)
    with tqdm(total=total, initial=total - left, desc=f"encode {plan.latent} [{rank + 1}/{world}]", unit="frame",
              disable=rank > 0) as bar:
        for rows, frames in (batch for shard in todo for batch in _batches(plan, columns, shard)):
            if done[rows].all():  # persisted before a kill (a batch is written whole or not at all)
                continue
            images = None if frames is None else torch.from_numpy(frames).permute(0, 3, 1, 2).to(plan.device)
            state = {k: torch.from_numpy(columns[k][rows]) for k in streams}
            with torch.no_grad():
                store.write(rows, *exports_of(encoder, plan.latent, images, state, robot, plan.tokens, plan.patch_grid))
            bar.update(len(rows))


def _batches(plan: EncodePlan, columns: dict, todo: np.ndarray):
    """(rows [B] into row order, frames [B, H, W, 3] uint8 or None) over the rows in `todo`."""
    if plan.camera is None:  # make_plan picks a camera exactly when the outputs read frames
        for start in range(0, len(todo), plan.batch_size):
            yield todo[start : start + plan.batch_size], None
        return
    frames = iter_frames(plan.dataset, plan.camera, columns["episode_index"][todo], columns["timestamp"][todo],
                         batch_size=plan.batch_size, fps=plan.fps)
    for picked, images in frames:
        yield todo[picked], images


def encoding_record(plan: EncodePlan, provenance: dict, dim: int) -> dict:
    """meta/kepler_encoding.json: which encoder made which feature, from what."""
    return {
        "tool": "kepler-encode-dataset",
        "lerobot_kepler_version": lerobot_kepler.__version__,
        "feature": plan.feature,
        "latent": plan.latent,
        "dim": dim,
        "tokens": plan.tokens,
        "patch_grid": plan.patch_grid,
        "camera": plan.camera,
        "robot_type": plan.robot_type,
        "source_dataset": str(plan.dataset),
        "dropped_cameras": plan.drop_cameras,
        **provenance,
    }
