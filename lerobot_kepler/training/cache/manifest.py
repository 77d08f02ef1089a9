"""A feature-cache folder's layout and its manifest: what the folder holds, which backbone made it, which
datasets are complete. A cache holds tokens of exactly one backbone and one token dtype; adding others is refused.

Layout of a cache folder (one sub-folder per converted dataset):

    manifest.json             format, version, backbone identity (timm name + sha256 of the weights,
                              image size, token shape), token dtype, and per dataset: source root,
                              robot type, rows, shard row ranges, split source, source fingerprint
                              (data.provenance: what the tokens came from), complete flag
    <dataset>/rows.npz        per-row packet fields (Table "chunk packet") and row metadata, written
                              once, atomically: motor [N,1,8,3] f32, motor_mask [N,8,3] bool,
                              ee [N,13,15] f32, ee_mask [N,13] bool, robot_id [N], ts [N],
                              episode_index, frame_index, held_out [N] bool, group [N] str, the
                              raw state / TCP pose / force-torque columns (probe targets), and the
                              raw scene columns a dataset has (SCENE_COLUMNS: read as the scene
                              modality by `kepler-train --scene-feature`)
    <dataset>/tokens-XXXXX.npy, done-XXXXX.npy (+ scales-XXXXX.npy for int8): the token shards (token_shards.py)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from lerobot_kepler.spec import features as kf

from lerobot_kepler.data.datasets import find_datasets
from lerobot_kepler.data.outputs import naming
from lerobot_kepler.training.cache.token_shards import TOKEN_DTYPES, TokenShard

CACHE_FORMAT = "kepler-feature-cache"
CACHE_VERSION = 1
MANIFEST = "manifest.json"
ROWS_FILE = "rows.npz"
DEFAULT_TOKEN_DTYPE = "float16"
DEFAULT_SHARD_ROWS = 16384  # 16384 x 196 x 768 x 2 B ~ 4.9 GB per ViT-B/16 fp16 shard
PACKET_KEYS = ("motor", "motor_mask", "ee", "ee_mask", "robot_id", "ts")
TARGET_COLUMNS = (kf.STATE, kf.TCP_POSE, kf.FORCE_TORQUE)
SCENE_COLUMNS = (kf.SCENE_STATE, kf.SCENE_STATE_MASK, kf.ENVIRONMENT_STATE)


def backbone_identity(backbone) -> dict:
    """What makes two caches' tokens comparable: the timm name, the sha256 of the weights as loaded, the
    image size and the compute precision (bf16 and fp32 tokens of the same weights never mix)."""
    return {"name": backbone.name, "weights_hash": backbone.weights_hash(), "image_size": int(backbone.image_size),
            "precision": getattr(backbone, "precision", "fp32")}


def write_json_atomic(path: Path, data: dict) -> None:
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


def open_manifest(cache_dir: Path, identity: dict, token_shape: list[int], token_dtype: str) -> dict:
    """The cache's manifest, created on first use; refuses a cache made by another backbone or in another dtype."""
    if not (cache_dir / MANIFEST).is_file():
        cache_dir.mkdir(parents=True, exist_ok=True)
        manifest = {"format": CACHE_FORMAT, "version": CACHE_VERSION, "backbone": identity,
                    "token_dtype": token_dtype, "token_shape": token_shape, "datasets": {}}
        write_json_atomic(cache_dir / MANIFEST, manifest)
        return manifest
    manifest = read_manifest(cache_dir)
    check_identity(cache_dir, manifest, identity)
    if manifest["token_dtype"] != token_dtype:
        raise ValueError(f"{cache_dir / MANIFEST}: cache holds {manifest['token_dtype']} tokens, refusing to add "
                         f"{token_dtype} ones (--token-dtype); use another cache folder")
    if manifest["token_shape"] != token_shape:
        raise ValueError(f"{cache_dir / MANIFEST}: token shape {manifest['token_shape']} != {token_shape}")
    return manifest


def dataset_shards(cache_dir: str | Path, manifest: dict, name: str) -> list[TokenShard]:
    """The token shards of one cached dataset, in row order."""
    num_tokens, vision_dim = manifest["token_shape"]
    return [TokenShard(Path(cache_dir) / name, i, start, stop, num_tokens, vision_dim, manifest["token_dtype"])
            for i, (start, stop) in enumerate(manifest["datasets"][name]["shards"])]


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


def is_complete(cache_dir: Path, roots: list[Path]) -> bool:
    """Whether every dataset of `roots` is already complete in the cache (nothing to write)."""
    try:
        entries = read_manifest(cache_dir)["datasets"]
    except ValueError:
        return False
    return all(r.name in entries and entries[r.name]["complete"] for r in roots)
