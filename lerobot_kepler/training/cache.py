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
    <dataset>/tokens-XXXXX.npy  patch tokens [rows of the shard, N_v, D_v] float16, memory-mapped
    <dataset>/done-XXXXX.npy    [rows of the shard] bool: True once those rows' tokens are on disk

Frames are decoded front to back once per video file (`data.frames.iter_frames`: random
access through LeRobotDataset seeks per frame). A killed run resumes: rows flagged done are not
recomputed. A cache holds features of exactly one backbone; writing with another one is refused.

Faults: one writer at a time (`data.outputs.writer_lock` on the cache folder, taken only when something
is left to compute, so runs reading a complete cache never wait); the free space is checked against the
shards' size (rows x tokens x width x 2 bytes) before they are created, and the shards are preallocated,
so a full disk is one error naming the file, never SIGBUS inside a mapped write.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from lerobot_kepler.spec import features as kf
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

from lerobot_kepler.data.datasets import find_datasets, load_dataset
from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.data.outputs import check_space, naming, preallocate, writer_lock
from lerobot_kepler.spec.packet import build_packet

logger = logging.getLogger(__name__)

CACHE_FORMAT = "kepler-feature-cache"
CACHE_VERSION = 1
MANIFEST = "manifest.json"
ROWS_FILE = "rows.npz"
TOKEN_DTYPE = np.float16
DEFAULT_SHARD_ROWS = 16384  # 16384 x 196 x 768 x 2 B ~ 4.9 GB per ViT-B/16 shard
PACKET_KEYS = ("motor", "motor_mask", "ee", "ee_mask", "robot_id", "ts")
TARGET_COLUMNS = (kf.STATE, kf.TCP_POSE, kf.FORCE_TORQUE)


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


def _open_manifest(cache_dir: Path, identity: dict, num_tokens: int, vision_dim: int) -> dict:
    """The cache's manifest, created on first use; refuses a cache made by another backbone."""
    if not (cache_dir / MANIFEST).is_file():
        cache_dir.mkdir(parents=True, exist_ok=True)
        manifest = {"format": CACHE_FORMAT, "version": CACHE_VERSION, "backbone": identity,
                    "token_dtype": np.dtype(TOKEN_DTYPE).name, "token_shape": [num_tokens, vision_dim], "datasets": {}}
        _write_json_atomic(cache_dir / MANIFEST, manifest)
        return manifest
    manifest = read_manifest(cache_dir)
    if manifest["backbone"] != identity:
        raise ValueError(
            f"{cache_dir / MANIFEST}: cache holds tokens of backbone {manifest['backbone']['name']} "
            f"(weights {manifest['backbone']['weights_hash'][:12]}, precision {manifest['backbone'].get('precision', 'fp32')}), refusing to add tokens of {identity['name']} "
            f"(weights {identity['weights_hash'][:12]}, precision {identity['precision']}); use another cache folder"
        )
    if manifest["token_shape"] != [num_tokens, vision_dim]:
        raise ValueError(f"{cache_dir / MANIFEST}: token shape {manifest['token_shape']} != [{num_tokens}, {vision_dim}]")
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


@dataclass
class _Shards:
    """Row -> (shard, offset) for one dataset's token shards."""

    folder: Path
    num_rows: int
    shard_rows: int
    num_tokens: int
    vision_dim: int

    def ranges(self) -> list[tuple[int, int]]:
        return [(s, min(s + self.shard_rows, self.num_rows)) for s in range(0, self.num_rows, self.shard_rows)]

    def paths(self, i: int) -> tuple[Path, Path]:
        return self.folder / f"tokens-{i:05d}.npy", self.folder / f"done-{i:05d}.npy"

    def missing_bytes(self) -> int:
        """Bytes the shards still need on disk: new shards in full, existing ones their unallocated blocks."""
        need = 0
        for i, (start, stop) in enumerate(self.ranges()):
            # + one block per file for the .npy header and the rounding of the last block
            full = (stop - start) * (self.num_tokens * self.vision_dim * np.dtype(TOKEN_DTYPE).itemsize + 1) + 2 * 4096
            have = sum(p.stat().st_blocks * 512 for p in self.paths(i) if p.is_file())
            need += max(0, full - have)
        return need

    def open(self, mode: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Memory maps of every shard's tokens and done flags ("w+" creates missing ones, preallocated)."""
        tokens, done = [], []
        for i, (start, stop) in enumerate(self.ranges()):
            tok_path, done_path = self.paths(i)
            if mode == "r" or tok_path.is_file():
                for path in (tok_path, done_path) if mode != "r" else ():
                    preallocate(path, path.stat().st_size)  # a shard made sparse by an older run or a failed one
                tokens.append(np.load(tok_path, mmap_mode="r" if mode == "r" else "r+"))
                done.append(np.load(done_path, mmap_mode="r" if mode == "r" else "r+"))
            else:
                shape = (stop - start, self.num_tokens, self.vision_dim)
                # done flags first: a tokens file on disk always has its flags file beside it
                with naming(done_path):
                    flags = np.lib.format.open_memmap(done_path, mode="w+", dtype=bool, shape=(stop - start,))
                with naming(tok_path):
                    shard = np.lib.format.open_memmap(tok_path, mode="w+", dtype=TOKEN_DTYPE, shape=shape)
                for path in (done_path, tok_path):
                    preallocate(path, path.stat().st_size)
                tokens.append(shard)
                done.append(flags)
        return tokens, done


def _cache_one(root: Path, cache_dir: Path, manifest: dict, backbone, batch_size: int, shard_rows: int,
               progress: bool) -> None:
    name = root.name
    entry = manifest["datasets"].get(name)
    if entry is not None and Path(entry["root"]) != root.resolve():
        raise ValueError(f"{cache_dir / MANIFEST}: dataset name {name!r} already cached from {entry['root']}, not {root}")
    if entry is not None and entry["complete"]:
        logger.info("feature cache: %s already complete", name)
        return
    probe_dataset = load_dataset(root)  # the evaluation's split rules: training sees the same groups
    folder = cache_dir / name
    folder.mkdir(exist_ok=True)
    if not (folder / ROWS_FILE).is_file():
        fields = _row_fields(probe_dataset)
        tmp = folder / "rows.tmp.npz"
        with naming(tmp):
            np.savez(tmp, **fields)
        os.replace(tmp, folder / ROWS_FILE)
    num_tokens, vision_dim = manifest["token_shape"]
    shards = _Shards(folder, len(probe_dataset), entry["shard_rows"] if entry else shard_rows, num_tokens, vision_dim)
    manifest["datasets"][name] = entry = {
        "root": str(root.resolve()), "robot_type": probe_dataset.robot_type, "num_rows": len(probe_dataset),
        "shard_rows": shards.shard_rows, "shards": shards.ranges(), "split_source": probe_dataset.split_source,
        "complete": False,
    }
    _write_json_atomic(cache_dir / MANIFEST, manifest)
    check_space(folder, shards.missing_bytes(), f"the token shards of {name} ({len(probe_dataset)} rows x {num_tokens} "
                f"tokens x {vision_dim} x {np.dtype(TOKEN_DTYPE).itemsize} bytes)")
    tokens, done = shards.open("w+")
    todo = len(probe_dataset) - sum(int(d.sum()) for d in done)
    bar = tqdm(total=len(probe_dataset), initial=len(probe_dataset) - todo, desc=f"cache {name}", unit="frame",
               disable=not progress)
    video_key = kf.IMAGE if kf.IMAGE in probe_dataset.video_keys else probe_dataset.video_keys[0]
    columns = probe_dataset.columns
    for rows, frames in iter_frames(root, video_key, columns["episode_index"], columns["timestamp"],
                                    batch_size=batch_size, fps=probe_dataset.fps):
        shard_of, offset = rows // shards.shard_rows, rows % shards.shard_rows
        pending = ~np.array([done[s][o] for s, o in zip(shard_of, offset)])
        if not pending.any():
            continue  # resumed: these rows were written before the kill
        out = backbone(torch.from_numpy(frames[pending])).cpu().numpy().astype(TOKEN_DTYPE)
        if not np.isfinite(out).all():
            raise ValueError(f"{root}: backbone tokens overflow {np.dtype(TOKEN_DTYPE).name} for rows {rows[pending][:5]}")
        for token, s, o in zip(out, shard_of[pending], offset[pending]):
            tokens[s][o] = token
        for s in np.unique(shard_of[pending]):
            tokens[s].flush()  # tokens reach the disk before their done flags do
        for s, o in zip(shard_of[pending], offset[pending]):
            done[s][o] = True
        for d in done:
            d.flush()
        bar.update(int(pending.sum()))
    bar.close()
    if not all(d.all() for d in done):
        raise ValueError(f"{root}: {sum(int((~d).sum()) for d in done)} rows got no decoded frame")
    entry["complete"] = True
    _write_json_atomic(cache_dir / MANIFEST, manifest)


def cache_features(dataset_paths, cache_dir: str | Path, backbone=None, batch_size: int = 32,
                   shard_rows: int = DEFAULT_SHARD_ROWS, progress: bool = True) -> Path:
    """Compute `backbone`'s patch tokens for every frame of the converted datasets at `dataset_paths`
    (dataset folders or folders of them) into `cache_dir`; resumable. Returns `cache_dir`.

    `backbone`: a `KeplerEncoderConfig` (its backbone fields are used; None = the paper's ViT-B/16), or an
    object with `forward(images [B,3,H,W] uint8) -> [B, N_v, D_v]`, `.name`, `.image_size`,
    `.weights_hash()` such as `lerobot_kepler.model.backbone.FrozenViTBackbone`."""
    if backbone is None or isinstance(backbone, KeplerEncoderConfig):
        backbone = FrozenViTBackbone(backbone or KeplerEncoderConfig())
    cache_dir = Path(cache_dir)
    roots = find_datasets([Path(p) for p in dataset_paths])
    names = [r.name for r in roots]
    if len(set(names)) != len(names):
        raise ValueError(f"dataset folder names must be unique within one cache, got {names}")
    probe = backbone(torch.zeros(1, 3, backbone.image_size, backbone.image_size, dtype=torch.uint8))
    # A complete cache is only read: no lock, so any number of runs may share it.
    lock = contextlib.nullcontext() if _complete(cache_dir, roots) else writer_lock(cache_dir, "feature-cache writer")
    with lock:
        manifest = _open_manifest(cache_dir, backbone_identity(backbone), int(probe.shape[1]), int(probe.shape[2]))
        for root in roots:
            _cache_one(root, cache_dir, manifest, backbone, batch_size, shard_rows, progress)
    logger.info("feature cache %s: %.0f bytes per frame", cache_dir, bytes_per_frame(cache_dir))
    return cache_dir


def _complete(cache_dir: Path, roots: list[Path]) -> bool:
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
    """Bytes on disk per cached frame (tokens + packet fields + flags), over the whole cache."""
    manifest = read_manifest(cache_dir)
    rows = sum(d["num_rows"] for d in manifest["datasets"].values())
    size = sum(p.stat().st_size for name in manifest["datasets"] for p in (Path(cache_dir) / name).iterdir())
    return size / max(rows, 1)


def open_dataset(cache_dir: str | Path, name: str) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """One complete cached dataset -> (row fields, token shard memory maps [rows, N_v, D_v] fp16)."""
    cache_dir = Path(cache_dir)
    entry = read_manifest(cache_dir)["datasets"].get(name)
    if entry is None or not entry["complete"]:
        raise ValueError(f"{cache_dir}: dataset {name!r} is {'not cached' if entry is None else 'incomplete; rerun kepler-cache'}")
    with np.load(cache_dir / name / ROWS_FILE, allow_pickle=False) as rows:
        fields = {k: rows[k] for k in rows.files}
    tokens, _ = _Shards(cache_dir / name, entry["num_rows"], entry["shard_rows"], 0, 0).open("r")
    return fields, tokens
