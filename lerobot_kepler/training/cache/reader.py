"""Reading a feature cache: one complete dataset's rows and tokens (what training and the probes read), its
size on disk, and how far an interrupted caching got."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_kepler.training.cache.manifest import ROWS_FILE, dataset_shards, read_manifest


def open_dataset(cache_dir: str | Path, name: str) -> tuple[dict[str, np.ndarray], list]:
    """One complete cached dataset -> (row fields, per shard its tokens [rows, N_v, D_v]: the fp16 memory map,
    or for bf16 / int8 caches a `token_shards.DecodedShard` whose `[rows]` gives float32)."""
    cache_dir = Path(cache_dir)
    manifest = read_manifest(cache_dir)
    entry = manifest["datasets"].get(name)
    if entry is None or not entry["complete"]:
        raise ValueError(f"{cache_dir}: dataset {name!r} is {'not cached' if entry is None else 'incomplete; rerun kepler-cache'}")
    with np.load(cache_dir / name / ROWS_FILE, allow_pickle=False) as rows:
        fields = {k: rows[k] for k in rows.files}
    return fields, [shard.reader() for shard in dataset_shards(cache_dir, manifest, name)]


def bytes_per_frame(cache_dir: str | Path) -> float:
    """Bytes on disk per cached frame (tokens + scales + packet fields + flags), over the whole cache."""
    manifest = read_manifest(cache_dir)
    rows = sum(d["num_rows"] for d in manifest["datasets"].values())
    size = sum(p.stat().st_size for name in manifest["datasets"] for p in (Path(cache_dir) / name).iterdir())
    return size / max(rows, 1)


def resume_point(cache_dir: str | Path) -> str:
    """How far an interrupted caching got, for the one-line Ctrl-C message (finished rows are kept)."""
    try:
        entries = read_manifest(cache_dir)["datasets"]
    except ValueError:
        return ""
    total = sum(e["num_rows"] for e in entries.values())
    done = sum(int(np.load(p, mmap_mode="r").sum()) for name in entries for p in (Path(cache_dir) / name).glob("done-*.npy"))
    return f"from row {done} of {total} cached so far ({cache_dir})"
