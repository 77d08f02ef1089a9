"""Feature cache: the frozen backbone's patch tokens for every frame, plus the chunk-packet fields.

Layout of a cache folder (one sub-folder per converted dataset):

    manifest.json             format, version, backbone identity (timm name + sha256 of the weights,
                              image size, token shape), token dtype, and per dataset: source root,
                              robot type, rows, shard row ranges, split source, complete flag
    <dataset>/rows.npz        per-row packet fields (Table "chunk packet") and row metadata, written
                              once, atomically: motor [N,1,8,3] f32, motor_mask [N,8,3] bool,
                              ee [N,13,15] f32, ee_mask [N,13] bool, robot_id [N], ts [N],
                              episode_index, frame_index, held_out [N] bool, group [N] str, and the
                              raw state / TCP pose / force-torque columns (probe targets)
    <dataset>/tokens-XXXXX.npy, done-XXXXX.npy (+ scales-XXXXX.npy for int8): the token shards (cache_shards.py)

A run has three steps: `prepare_cache` (one process: the manifest, rows.npz, the free-space check),
`cache_shards` (every task: the shards `data.shards.owned_shards` gives it), `finalize_cache` (one
process: checks that every row of every shard is done, then marks the datasets complete). `cache_features`
runs them in one process, or across the ranks of a torchrun / accelerate launch (RANK, WORLD_SIZE:
rank 0 prepares and finalizes, each rank fills its shards); `cache_pipeline.py` runs them as datatrove tasks.
Any split gives the same cache, byte for byte, as one process (cache_shards.py says why).

Frames are decoded front to back once per video file (`data.frames.iter_frames`). A killed run (any
rank) resumes: rows flagged done are not recomputed, whatever the new task count. A cache holds features
of exactly one backbone and one token dtype; writing with another one is refused.

Faults: one writer at a time (`data.outputs.writer_lock` on the cache folder, held by the process that
prepares, taken only when something is left to compute, so runs reading a complete cache never wait);
the free space is checked against the shards' size before they are created, and the shards are
preallocated, so a full disk is one error naming the file, never SIGBUS inside a mapped write. A rank
that fails hands its error to every rank (`data.shards.on_all_ranks`), so none waits forever for it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from datetime import timedelta
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_kepler.spec import features as kf
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

from lerobot_kepler.data.datasets import find_datasets, load_dataset, split_fingerprint
from lerobot_kepler.data.outputs import check_space, naming, writer_lock
from lerobot_kepler.data.shards import launch_rank, on_all_ranks, owned_shards, process_group, row_ranges
from lerobot_kepler.spec.packet import build_packet
from lerobot_kepler.training.cache_shards import TOKEN_DTYPES, TokenShard, fill_shard, token_bytes

logger = logging.getLogger(__name__)

CACHE_FORMAT = "kepler-feature-cache"
CACHE_VERSION = 1
MANIFEST = "manifest.json"
ROWS_FILE = "rows.npz"
DEFAULT_TOKEN_DTYPE = "float16"
DEFAULT_SHARD_ROWS = 16384  # 16384 x 196 x 768 x 2 B ~ 4.9 GB per ViT-B/16 fp16 shard
PACKET_KEYS = ("motor", "motor_mask", "ee", "ee_mask", "robot_id", "ts")
TARGET_COLUMNS = (kf.STATE, kf.TCP_POSE, kf.FORCE_TORQUE)
# The ranks wait for each other twice: while rank 0 prepares (rows.npz of every dataset) and until the
# slowest rank has filled its shards. Both can take hours on a corpus like RH20T; torch's default is 30 min.
COLLECTIVE_TIMEOUT = timedelta(hours=12)


def backbone_identity(backbone) -> dict:
    """What makes two caches' tokens comparable: the timm name, the sha256 of the weights as loaded, the
    image size and the compute precision (bf16 and fp32 tokens of the same weights never mix)."""
    return {"name": backbone.name, "weights_hash": backbone.weights_hash(), "image_size": int(backbone.image_size),
            "precision": getattr(backbone, "precision", "fp32")}


def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    with naming(tmp):
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def read_manifest(cache_dir: str | Path) -> dict:
    path = Path(cache_dir) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a readable feature-cache manifest ({err})") from err
    if manifest.get("format") != CACHE_FORMAT or manifest.get("version") != CACHE_VERSION:
        raise ValueError(f"{path}: not a {CACHE_FORMAT} v{CACHE_VERSION} manifest")
    return manifest


def check_identity(cache_dir: Path, manifest: dict, identity: dict) -> None:
    """Refuse tokens of another backbone, weights or precision than the manifest's. Every task that writes
    checks its own backbone: "auto" precision resolves per machine (a login node and a GPU node differ)."""
    if manifest["backbone"] != identity:
        raise ValueError(
            f"{Path(cache_dir) / MANIFEST}: cache holds tokens of backbone {manifest['backbone']['name']} "
            f"(weights {manifest['backbone']['weights_hash'][:12]}, precision {manifest['backbone'].get('precision', 'fp32')}), refusing to add tokens of {identity['name']} "
            f"(weights {identity['weights_hash'][:12]}, precision {identity['precision']}); use another cache folder"
        )


def _open_manifest(cache_dir: Path, identity: dict, token_shape: list[int], token_dtype: str) -> dict:
    """The cache's manifest, created on first use; refuses a cache made by another backbone or in another dtype."""
    if not (cache_dir / MANIFEST).is_file():
        cache_dir.mkdir(parents=True, exist_ok=True)
        manifest = {"format": CACHE_FORMAT, "version": CACHE_VERSION, "backbone": identity,
                    "token_dtype": token_dtype, "token_shape": token_shape, "datasets": {}}
        _write_json_atomic(cache_dir / MANIFEST, manifest)
        return manifest
    manifest = read_manifest(cache_dir)
    check_identity(cache_dir, manifest, identity)
    if manifest["token_dtype"] != token_dtype:
        raise ValueError(f"{cache_dir / MANIFEST}: cache holds {manifest['token_dtype']} tokens, refusing to add "
                         f"{token_dtype} ones (--token-dtype); use another cache folder")
    if manifest["token_shape"] != token_shape:
        raise ValueError(f"{cache_dir / MANIFEST}: token shape {manifest['token_shape']} != {token_shape}")
    return manifest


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
    fields.update({k: columns[k].astype(np.float32) for k in TARGET_COLUMNS if k in columns})
    return fields


def dataset_shards(cache_dir: str | Path, manifest: dict, name: str) -> list[TokenShard]:
    """The token shards of one cached dataset, in row order."""
    num_tokens, vision_dim = manifest["token_shape"]
    return [TokenShard(Path(cache_dir) / name, i, start, stop, num_tokens, vision_dim, manifest["token_dtype"])
            for i, (start, stop) in enumerate(manifest["datasets"][name]["shards"])]


def _write_rows(folder: Path, fields: dict[str, np.ndarray]) -> None:
    tmp = folder / "rows.tmp.npz"
    with naming(tmp):
        np.savez(tmp, **fields)
    os.replace(tmp, folder / ROWS_FILE)


def _prepare_one(root: Path, cache_dir: Path, manifest: dict, shard_rows: int) -> None:
    name = root.name
    entry = manifest["datasets"].get(name)
    if entry is not None and Path(entry["root"]) != root.resolve():
        raise ValueError(f"{cache_dir / MANIFEST}: dataset name {name!r} already cached from {entry['root']}, not {root}")
    fingerprint = split_fingerprint(root)
    if entry is not None and entry["complete"] and entry.get("split_fingerprint") == fingerprint:
        logger.info("feature cache: %s already complete", name)
        return
    probe_dataset = load_dataset(root)  # the evaluation's split rules: training sees the same groups
    folder = cache_dir / name
    folder.mkdir(exist_ok=True)
    if not (folder / ROWS_FILE).is_file():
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
        _write_json_atomic(cache_dir / MANIFEST, manifest)
        return
    shard_rows = entry["shard_rows"] if entry else shard_rows  # a resumed cache keeps its shard boundaries
    manifest["datasets"][name] = {
        "root": str(root.resolve()), "robot_type": probe_dataset.robot_type, "num_rows": len(probe_dataset),
        "shard_rows": shard_rows, "shards": row_ranges(len(probe_dataset), shard_rows),
        "split_source": probe_dataset.split_source, "split_fingerprint": fingerprint, "complete": False,
    }
    _write_json_atomic(cache_dir / MANIFEST, manifest)
    num_tokens, vision_dim = manifest["token_shape"]
    check_space(folder, sum(s.missing_bytes() for s in dataset_shards(cache_dir, manifest, name)),
                f"the token shards of {name} ({len(probe_dataset)} rows x "
                f"{token_bytes(manifest['token_dtype'], num_tokens, vision_dim)} bytes of {manifest['token_dtype']} tokens)")


def prepare_cache(roots: list[Path], cache_dir: Path, identity: dict, token_shape: list[int], shard_rows: int,
                  token_dtype: str) -> dict:
    """Step 1, one process: the manifest (checked against the backbone and dtype), every dataset's rows.npz
    and shard plan, the free-space check. Returns the manifest."""
    manifest = _open_manifest(cache_dir, identity, token_shape, token_dtype)
    for root in roots:
        _prepare_one(root, cache_dir, manifest, shard_rows)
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
        video_key = kf.IMAGE if kf.IMAGE in ds.video_keys else ds.video_keys[0]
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
        _write_json_atomic(cache_dir / MANIFEST, manifest)
    if missing:
        raise ValueError(f"{cache_dir}: rows not cached yet {missing} (a task failed or was killed); "
                         "rerun the same command to resume")


def load_backbone(backbone):
    """A backbone from a `KeplerEncoderConfig` (None = the paper's ViT-B/16), or `backbone` itself."""
    if backbone is None or isinstance(backbone, KeplerEncoderConfig):
        return FrozenViTBackbone(backbone or KeplerEncoderConfig())
    return backbone


def to_launch_device(backbone, task: int | None = None):
    """`backbone` on this process's GPU when it has one: a torchrun rank's LOCAL_RANK; a datatrove task's
    first visible one where Slurm or Ray set CUDA_VISIBLE_DEVICES per task, else (the local executor sets
    neither) GPU `task` modulo the GPUs, so local tasks spread over them. Frames are moved by the backbone."""
    if torch.cuda.is_available():
        local_rank = os.environ.get("LOCAL_RANK")
        if local_rank is not None or task is None or "CUDA_VISIBLE_DEVICES" in os.environ:
            index = int(local_rank or 0)
        else:
            index = task % torch.cuda.device_count()
        backbone.to(f"cuda:{index}")
    return backbone


def token_shape(backbone) -> list[int]:
    probe = backbone(torch.zeros(1, 3, backbone.image_size, backbone.image_size, dtype=torch.uint8))
    return [int(probe.shape[1]), int(probe.shape[2])]


def resolve_token_dtype(cache_dir: Path, token_dtype: str | None) -> str:
    """`token_dtype` checked; None = the existing cache's, else DEFAULT_TOKEN_DTYPE."""
    if token_dtype is None:
        token_dtype = read_manifest(cache_dir)["token_dtype"] if (cache_dir / MANIFEST).is_file() else DEFAULT_TOKEN_DTYPE
    if token_dtype not in TOKEN_DTYPES:
        raise ValueError(f"token_dtype (--token-dtype) must be one of {TOKEN_DTYPES}, got {token_dtype!r}")
    return token_dtype


def dataset_roots(dataset_paths) -> list[Path]:
    roots = find_datasets([Path(p) for p in dataset_paths])
    names = [r.name for r in roots]
    if len(set(names)) != len(names):
        raise ValueError(f"dataset folder names must be unique within one cache, got {names}")
    return roots


def cache_features(dataset_paths, cache_dir: str | Path, backbone=None, batch_size: int = 32,
                   shard_rows: int = DEFAULT_SHARD_ROWS, progress: bool = True, token_dtype: str | None = None) -> Path:
    """Compute `backbone`'s patch tokens for every frame of the converted datasets at `dataset_paths`
    (dataset folders or folders of them) into `cache_dir`; resumable. Returns `cache_dir`. Under torchrun /
    accelerate every rank calls it: the ranks split the shards (module docstring).

    `backbone`: a `KeplerEncoderConfig` (its backbone fields are used; None = the paper's ViT-B/16), or an
    object with `forward(images [B,3,H,W] uint8) -> [B, N_v, D_v]`, `.name`, `.image_size`,
    `.weights_hash()` such as `lerobot_kepler.model.backbone.FrozenViTBackbone`.
    `token_dtype`: one of TOKEN_DTYPES (cache_shards.py); None = the existing cache's (so that training reads
    a cache of any dtype), else DEFAULT_TOKEN_DTYPE."""
    cache_dir = Path(cache_dir)
    token_dtype = resolve_token_dtype(cache_dir, token_dtype)
    backbone = load_backbone(backbone)
    roots = dataset_roots(dataset_paths)
    shape = token_shape(backbone)
    rank, world = launch_rank()
    with process_group(world, COLLECTIVE_TIMEOUT), contextlib.ExitStack() as lock:
        complete = is_complete(cache_dir, roots)
        identity = None if complete else backbone_identity(backbone)  # one weights hash per process

        def prepare() -> None:
            if rank == 0:
                if not complete:  # a complete cache is only read: no lock, so any number of runs may share it
                    lock.enter_context(writer_lock(cache_dir, "feature-cache writer"))
                prepare_cache(roots, cache_dir, identity or backbone_identity(backbone), shape, shard_rows, token_dtype)

        on_all_ranks(world, prepare)
        on_all_ranks(world, lambda: cache_shards(cache_dir, roots, backbone, rank, world, batch_size, progress and rank == 0,
                                                 identity=identity))
        on_all_ranks(world, lambda: rank == 0 and finalize_cache(cache_dir, roots))
    logger.info("feature cache %s: %.0f bytes per frame", cache_dir, bytes_per_frame(cache_dir))
    return cache_dir


def is_complete(cache_dir: Path, roots: list[Path]) -> bool:
    """Whether every dataset of `roots` is already complete in the cache (nothing to write)."""
    try:
        entries = read_manifest(cache_dir)["datasets"]
    except ValueError:
        return False
    return all(r.name in entries and entries[r.name]["complete"] for r in roots)


def resume_point(cache_dir: str | Path) -> str:
    """How far an interrupted caching got, for the one-line Ctrl-C message (finished rows are kept)."""
    try:
        entries = read_manifest(cache_dir)["datasets"]
    except ValueError:
        return ""
    total = sum(e["num_rows"] for e in entries.values())
    done = sum(int(np.load(p, mmap_mode="r").sum()) for name in entries for p in (Path(cache_dir) / name).glob("done-*.npy"))
    return f"from row {done} of {total} cached so far ({cache_dir})"


def bytes_per_frame(cache_dir: str | Path) -> float:
    """Bytes on disk per cached frame (tokens + scales + packet fields + flags), over the whole cache."""
    manifest = read_manifest(cache_dir)
    rows = sum(d["num_rows"] for d in manifest["datasets"].values())
    size = sum(p.stat().st_size for name in manifest["datasets"] for p in (Path(cache_dir) / name).iterdir())
    return size / max(rows, 1)


def open_dataset(cache_dir: str | Path, name: str) -> tuple[dict[str, np.ndarray], list]:
    """One complete cached dataset -> (row fields, per shard its tokens [rows, N_v, D_v]: the fp16 memory map,
    or for bf16 / int8 caches a `cache_shards.DecodedShard` whose `[rows]` gives float32)."""
    cache_dir = Path(cache_dir)
    manifest = read_manifest(cache_dir)
    entry = manifest["datasets"].get(name)
    if entry is None or not entry["complete"]:
        raise ValueError(f"{cache_dir}: dataset {name!r} is {'not cached' if entry is None else 'incomplete; rerun kepler-cache'}")
    with np.load(cache_dir / name / ROWS_FILE, allow_pickle=False) as rows:
        fields = {k: rows[k] for k in rows.files}
    return fields, [shard.reader() for shard in dataset_shards(cache_dir, manifest, name)]
