"""What a converted dataset's frames are, read without decoding one: the camera the encoder's tokens come
from, its frame size and robot type, and a content fingerprint of those frames.

    source_fingerprint(root) -> {"camera": key, "videos": {path: {"bytes": n, "sha256": hex}},
                                 "episodes": sha256 hex, "timestamps": sha256 hex, "rows": N}
    source_changes(old, new) -> ["videos/.../file-000.mp4: content differs (same 12542 bytes)", ...]

The fingerprint is what a frame's tokens are a function of: the bytes of the camera's video files, each
episode's place in them (meta/episodes: chunk, file, from/to timestamp) and every row's timestamp in its
episode (data/*/*.parquet, row order): the frame of a row is the one nearest that time (data.frames).
It hashes the files' bytes in chunks, several files at once (sha256 releases the GIL: about 2 s per GB on
one core of this 2-core machine, against hours of decoding and backbone for the same frames), and reads two
columns of the data files; nothing else of the dataset (the states, added latent columns) enters it.
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from lerobot_kepler.spec import features as kf

INFO = Path("meta") / "info.json"
CHUNK_BYTES = 8 << 20
EPISODE_VIDEO_COLUMNS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")


def read_info(root: str | Path) -> dict:
    path = Path(root) / INFO
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read the dataset's info ({err})") from err


def video_keys(info: dict) -> list[str]:
    return [k for k, spec in info["features"].items() if spec["dtype"] == "video"]


def token_camera(keys: list[str]) -> str:
    """The camera whose frames the encoder sees: the converter's primary image, else the first video."""
    if not keys:
        raise ValueError("no video feature")
    return kf.IMAGE if kf.IMAGE in keys else keys[0]


def frame_size(info: dict, key: str) -> list[int]:
    """[H, W] of video feature `key` (info.json's shape is [H, W, C], names height, width, channels)."""
    spec = info["features"][key]
    names = spec.get("names") or ["height", "width", "channels"]
    shape = dict(zip(names, spec["shape"]))
    return [int(shape.get("height", spec["shape"][0])), int(shape.get("width", spec["shape"][1]))]


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(CHUNK_BYTES):
            digest.update(block)
    return digest.hexdigest()


def _columns_sha256(files: list[Path], columns: list[str]) -> tuple[str, int]:
    """sha256 of `columns` of the parquet `files`, in file and row order, as float64 / int64 values; row count."""
    digest, rows = hashlib.sha256(), 0
    for path in files:
        table = pq.read_table(path, columns=columns)
        rows += table.num_rows
        for name in columns:
            values = table.column(name).to_numpy()
            digest.update(name.encode() + b"\0")
            digest.update(np.ascontiguousarray(values, dtype="<f8" if values.dtype.kind == "f" else "<i8").tobytes())
    return digest.hexdigest(), rows


def source_fingerprint(root: str | Path) -> dict:
    """The content fingerprint of the frames of converted dataset `root` (module docstring)."""
    root = Path(root)
    info = read_info(root)
    keys = video_keys(info)
    if not keys:
        raise ValueError(f"{root / INFO}: the dataset has no video feature to take frames from")
    camera = token_camera(keys)
    files = [p for p in sorted((root / "videos" / camera).rglob("*")) if p.is_file()]
    with ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1)) as pool:
        hashes = list(pool.map(file_sha256, files))
    videos = {str(p.relative_to(root)): {"bytes": p.stat().st_size, "sha256": h} for p, h in zip(files, hashes)}
    episodes, _ = _columns_sha256(sorted((root / "meta" / "episodes").glob("*/*.parquet")),
                                  ["episode_index", *(f"videos/{camera}/{c}" for c in EPISODE_VIDEO_COLUMNS)])
    timestamps, rows = _columns_sha256(sorted((root / "data").glob("*/*.parquet")), ["episode_index", "timestamp"])
    return {"camera": camera, "videos": videos, "episodes": episodes, "timestamps": timestamps, "rows": rows}


def source_changes(old: dict, new: dict) -> list[str]:
    """What differs between two `source_fingerprint`s, one short phrase each (empty when equal)."""
    if old.get("camera") != new["camera"]:
        return [f"camera {old.get('camera')} -> {new['camera']}"]
    changes = []
    before, after = old.get("videos", {}), new["videos"]
    if gone := sorted(set(before) - set(after)):
        changes.append(f"video files gone {gone}")
    if added := sorted(set(after) - set(before)):
        changes.append(f"video files added {added}")
    for path in sorted(set(before) & set(after)):
        a, b = before[path], after[path]
        if a["bytes"] != b["bytes"]:
            changes.append(f"{path}: {a['bytes']} -> {b['bytes']} bytes")
        elif a["sha256"] != b["sha256"]:
            changes.append(f"{path}: content differs (same {a['bytes']} bytes)")
    if old.get("rows") != new["rows"]:
        changes.append(f"rows {old.get('rows')} -> {new['rows']}")
    elif old.get("timestamps") != new["timestamps"]:
        changes.append("frame timestamps differ")
    if old.get("episodes") != new["episodes"]:
        changes.append("episodes' places in the video files differ (meta/episodes)")
    return changes
