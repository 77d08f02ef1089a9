"""The three steps of a cache run, which every launcher runs alike (one process, torchrun ranks: launch.py;
datatrove tasks: pipeline.py):

1. `prepare_cache` (one process): the manifest, every dataset's rows.npz and shard plan, the free-space check;
2. `cache_shards` (every task): the token shards `data.shards.owned_shards` gives it;
3. `finalize_cache` (one process): checks that every row of every shard is done, then marks the datasets complete.

Any split gives the same cache, byte for byte, as one process (token_shards.py says why). Frames are decoded
front to back once per video file (`data.frames.iter_frames`). A killed task resumes: rows flagged done are
not recomputed, whatever the new task count. The free space is checked against the shards' size before they
are created, and the shards are preallocated, so a full disk is one error naming the file, never SIGBUS
inside a mapped write.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_kepler.spec import features as kf

from lerobot_kepler.data.datasets import load_dataset, split_fingerprint
from lerobot_kepler.data.outputs import check_space, naming
from lerobot_kepler.data.provenance import source_changes, source_fingerprint, token_camera
from lerobot_kepler.data.shards import owned_shards, row_ranges
from lerobot_kepler.spec.packet import build_packet
from lerobot_kepler.training.cache.manifest import (MANIFEST, PACKET_KEYS, ROWS_FILE, SCENE_COLUMNS, TARGET_COLUMNS, backbone_identity,
                                                    check_identity, dataset_shards, open_manifest, read_manifest,
                                                    write_json_atomic)
from lerobot_kepler.training.cache.token_shards import TokenShard, fill_shard, token_bytes

logger = logging.getLogger(__name__)


def _row_fields(probe_dataset) -> dict[str, np.ndarray]:
    """Packet fields and row metadata of every row of one converted dataset."""
    columns = probe_dataset.columns
    if probe_dataset.robot is None:
        raise ValueError(f"{probe_dataset.root}: robot_type {probe_dataset.robot_type!r} has no Kepler robot schema")
    missing = [k for k in (kf.STATE, kf.JOINT_VELOCITY, kf.EE_WINDOW, kf.EE_WINDOW_MASK, kf.SOURCE_TIMESTAMP_MS) if k not in columns]
    if missing:
        raise ValueError(f"{probe_dataset.root}: not a converted dataset, lacks features {missing}")
    frame = {k: columns[k] for k in columns if k.startswith("observation.")}
    packet = build_packet(frame, probe_dataset.robot)
    fields = {k: np.ascontiguousarray(packet[k]) for k in PACKET_KEYS}
    fields.update(
        episode_index=columns["episode_index"].reshape(-1).astype(np.int64),
        frame_index=columns["frame_index"].reshape(-1).astype(np.int64),
        held_out=probe_dataset.held_out,
        group=probe_dataset.group.astype(str),
    )
    fields.update({k: columns[k].astype(np.float32) for k in (*TARGET_COLUMNS, *SCENE_COLUMNS) if k in columns})
    return fields


def _lacks_scene(folder: Path, root: Path) -> bool:
    """Whether the cached rows.npz lacks a scene column the dataset declares (a cache made before scene
    columns were cached): its rows are re-read, the tokens kept."""
    if not (folder / ROWS_FILE).is_file():
        return False
    declared = json.loads((root / "meta" / "info.json").read_text())["features"]
    with np.load(folder / ROWS_FILE, allow_pickle=False) as rows:
        return any(k in declared and k not in rows.files for k in SCENE_COLUMNS)


def _write_rows(folder: Path, fields: dict[str, np.ndarray]) -> None:
    tmp = folder / "rows.tmp.npz"
    with naming(tmp):
        np.savez(tmp, **fields)
    os.replace(tmp, folder / ROWS_FILE)


def _refuse_changed(root: Path, cache_dir: Path, manifest: dict, source: dict) -> None:
    """ValueError, one line naming the dataset and what changed, if its frames changed since it was cached."""
    entry = manifest["datasets"].get(root.name)
    changes = source_changes(entry["source"], source) if entry is not None and "source" in entry else []
    if changes:
        raise ValueError(f"{cache_dir / MANIFEST}: dataset {root.name} ({root}) changed since its tokens were cached: "
                         f"{'; '.join(changes)}; rerun kepler-cache with --rebuild to recompute them, or use another cache folder")


def _check_source(root: Path, cache_dir: Path, manifest: dict, source: dict, rebuild: bool) -> dict | None:
    """The dataset's manifest entry, if its tokens and rows may be kept: refused (one line naming the dataset
    and what changed) when the frames they came from changed since, unless `rebuild`, which drops them."""
    name = root.name
    entry = manifest["datasets"].get(name)
    if entry is None:
        return None
    if "source" not in entry:  # a cache made before sources were fingerprinted: nothing to compare with
        logger.warning("WARNING: feature cache %s: %s was cached before its source was fingerprinted; recording the "
                       "current one (rerun kepler-cache with --rebuild if the dataset was replaced since)", cache_dir, name)
        entry["source"] = source
        write_json_atomic(cache_dir / MANIFEST, manifest)
        return entry
    changes = source_changes(entry["source"], source)
    if not changes:
        return entry
    if not rebuild:
        _refuse_changed(root, cache_dir, manifest, source)
    logger.info("feature cache: %s changed since it was cached (%s): recomputing it", name, "; ".join(changes))
    shutil.rmtree(cache_dir / name, ignore_errors=True)
    del manifest["datasets"][name]
    write_json_atomic(cache_dir / MANIFEST, manifest)
    return None


def _prepare_one(root: Path, cache_dir: Path, manifest: dict, shard_rows: int, source: dict, rebuild: bool) -> None:
    name = root.name
    entry = manifest["datasets"].get(name)
    if entry is not None and Path(entry["root"]) != root.resolve():
        raise ValueError(f"{cache_dir / MANIFEST}: dataset name {name!r} already cached from {entry['root']}, not {root}")
    entry = _check_source(root, cache_dir, manifest, source, rebuild)
    fingerprint = split_fingerprint(root)
    folder = cache_dir / name
    lacks_scene = _lacks_scene(folder, root)
    if entry is not None and entry["complete"] and entry.get("split_fingerprint") == fingerprint and not lacks_scene:
        logger.info("feature cache: %s already complete", name)
        return
    probe_dataset = load_dataset(root)  # the evaluation's split rules: training sees the same groups
    folder.mkdir(exist_ok=True)
    if not (folder / ROWS_FILE).is_file() or lacks_scene:
        _write_rows(folder, _row_fields(probe_dataset))
    elif entry is not None and entry.get("split_fingerprint") != fingerprint:
        # The tokens do not depend on the split, the rows' held_out and group do: re-read them, so that
        # training never sees rows the probe now holds out.
        with np.load(folder / ROWS_FILE, allow_pickle=False) as rows:
            fields = dict(rows)
        fields.update(held_out=probe_dataset.held_out, group=probe_dataset.group.astype(str))
        _write_rows(folder, fields)
        logger.info("feature cache: %s: its split changed (%s), held-out rows re-read", name, probe_dataset.split_source)
    if entry is not None and entry["complete"]:
        manifest["datasets"][name].update(split_source=probe_dataset.split_source, split_fingerprint=fingerprint)
        write_json_atomic(cache_dir / MANIFEST, manifest)
        return
    shard_rows = entry["shard_rows"] if entry else shard_rows  # a resumed cache keeps its shard boundaries
    manifest["datasets"][name] = {
        "root": str(root.resolve()), "robot_type": probe_dataset.robot_type, "num_rows": len(probe_dataset),
        "shard_rows": shard_rows, "shards": row_ranges(len(probe_dataset), shard_rows),
        "split_source": probe_dataset.split_source, "split_fingerprint": fingerprint, "source": source, "complete": False,
    }
    write_json_atomic(cache_dir / MANIFEST, manifest)
    num_tokens, vision_dim = manifest["token_shape"]
    check_space(folder, sum(s.missing_bytes() for s in dataset_shards(cache_dir, manifest, name)),
                f"the token shards of {name} ({len(probe_dataset)} rows x "
                f"{token_bytes(manifest['token_dtype'], num_tokens, vision_dim)} bytes of {manifest['token_dtype']} tokens)")


def prepare_cache(roots: list[Path], cache_dir: Path, identity: dict, token_shape: list[int], shard_rows: int,
                  token_dtype: str, rebuild: bool = False) -> dict:
    """Step 1, one process: the manifest (checked against the backbone and dtype), every dataset's rows.npz
    and shard plan, the free-space check. Returns the manifest.

    A dataset already in the cache is checked against the source fingerprint its entry records
    (`data.provenance`: its video files' sizes and sha256, its episodes' places in them, its frame timestamps):
    one that changed is refused, naming it and what changed; `rebuild` drops its rows and tokens instead, so
    that it is computed again as in a fresh cache. Unchanged datasets are kept either way."""
    manifest = open_manifest(cache_dir, identity, token_shape, token_dtype)
    sources = [source_fingerprint(root) for root in roots]
    if not rebuild:  # every dataset is checked before any is written
        for root, source in zip(roots, sources):
            _refuse_changed(root, cache_dir, manifest, source)
    for root, source in zip(roots, sources):
        _prepare_one(root, cache_dir, manifest, shard_rows, source, rebuild)
    return manifest


def shard_plan(cache_dir: Path, roots: list[Path]) -> list[tuple[Path, TokenShard, bool]]:
    """Every shard of `roots` in one order all tasks compute alike: (dataset root, shard, dataset complete)."""
    manifest = read_manifest(cache_dir)
    return [(root, shard, manifest["datasets"][root.name]["complete"])
            for root in roots for shard in dataset_shards(cache_dir, manifest, root.name)]


def cache_shards(cache_dir: str | Path, roots: list[Path], backbone, rank: int = 0, world: int = 1,
                 batch_size: int = 32, progress: bool = True, identity: dict | None = None) -> int:
    """Step 2, task `rank` of `world`: fill the shards it owns; returns the number of rows it wrote.
    `identity`: this process's backbone_identity(backbone) when the caller has it (hashing ViT-B's weights
    takes seconds), else computed here."""
    plan = shard_plan(Path(cache_dir), roots)
    if any(not complete for _, _, complete in plan):
        check_identity(Path(cache_dir), read_manifest(cache_dir), identity or backbone_identity(backbone))
    mine = [(root, shard) for root, shard, complete in (plan[i] for i in owned_shards(len(plan), rank, world)) if not complete]
    bar = tqdm(total=sum(s.rows for _, s in mine), initial=sum(s.done_rows() for _, s in mine),
               desc=f"cache {Path(cache_dir).name} [{rank + 1}/{world}]", unit="frame", disable=not progress)
    written, loaded = 0, {}
    for root, shard in mine:
        if root not in loaded:
            loaded = {root: load_dataset(root)}  # one dataset's columns at a time
        ds = loaded[root]
        video_key = token_camera(list(ds.video_keys))
        written += fill_shard(shard, root, video_key, ds.columns["episode_index"], ds.columns["timestamp"], ds.fps,
                              backbone, batch_size, bar)
    bar.close()
    logger.info("feature cache %s: task %d of %d wrote %d rows (%d shards)", cache_dir, rank, world, written, len(mine))
    return written


def finalize_cache(cache_dir: str | Path, roots: list[Path]) -> None:
    """Step 3, one process: mark the datasets complete once every row of every shard is flagged done."""
    cache_dir = Path(cache_dir)
    manifest = read_manifest(cache_dir)
    missing = {}
    for root, shard, complete in shard_plan(cache_dir, roots):
        if not complete and not shard.is_done():
            missing[root.name] = missing.get(root.name, 0) + shard.rows - shard.done_rows()
    pending = [r.name for r in roots if not manifest["datasets"][r.name]["complete"]]
    for name in pending:
        manifest["datasets"][name]["complete"] = name not in missing
    if pending:
        write_json_atomic(cache_dir / MANIFEST, manifest)
    if missing:
        raise ValueError(f"{cache_dir}: rows not cached yet {missing} (a task failed or was killed); "
                         "rerun the same command to resume")


def token_shape(backbone) -> list[int]:
    probe = backbone(torch.zeros(1, 3, backbone.image_size, backbone.image_size, dtype=torch.uint8))
    return [int(probe.shape[1]), int(probe.shape[2])]
