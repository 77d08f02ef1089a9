"""Token shards of a feature cache: their files, their token dtypes, and the backbone pass that fills one.

A shard is up to `shard_rows` consecutive rows of one dataset:

    tokens-XXXXX.npy   [rows, N_v, D_v] in the cache's token dtype (TOKEN_DTYPES)
    scales-XXXXX.npy   [rows, N_v] float32, int8 caches only: token = int8 values x its scale
    done-XXXXX.npy     [rows] bool: True once those rows' tokens are on disk

One task fills a shard (`data.shards.owned_shards`), so tasks never write the same file. Frames are
batched within one shard, from its first row, however many tasks run: each row's tokens come out of
the same batch in a one-process and in an N-process run, so the caches are equal byte for byte (a
matmul may round a row differently inside another batch). A resumed batch is recomputed whole, and only
its rows not flagged done are written, for the same reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lerobot_kepler.data.frames import iter_frames
from lerobot_kepler.data.outputs import naming, preallocate

# float16: the paper's cache. bfloat16: fp32's range at fp16's size (kept as its raw uint16 bits: numpy has
# no bfloat16). int8: half the bytes, each token scaled by its own absmax / 127.
TOKEN_DTYPES = ("float16", "bfloat16", "int8")
_STORED = {"float16": np.float16, "bfloat16": np.uint16, "int8": np.int8}
INT8_MAX = 127


def token_bytes(dtype: str, num_tokens: int, vision_dim: int) -> int:
    """Bytes of one frame's tokens on disk (its scales included)."""
    scales = num_tokens * 4 if dtype == "int8" else 0
    return num_tokens * vision_dim * np.dtype(_STORED[dtype]).itemsize + scales


def encode_tokens(tokens: torch.Tensor, dtype: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Backbone tokens [B, N, D] float32 -> (stored values, per-token scales [B, N] for int8, else None)."""
    if dtype == "float16":
        return tokens.numpy().astype(np.float16), None
    if dtype == "bfloat16":
        return tokens.to(torch.bfloat16).view(torch.int16).numpy().view(np.uint16), None
    scale = tokens.abs().amax(dim=-1) / INT8_MAX
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))  # an all-zero token stays zero
    values = torch.round(tokens / scale[..., None]).clamp(-INT8_MAX, INT8_MAX).to(torch.int8)
    return values.numpy(), scale.numpy().astype(np.float32)


def decode_tokens(values: np.ndarray, scales: np.ndarray | None, dtype: str) -> np.ndarray:
    """Stored values (and int8 scales) -> tokens float32."""
    if dtype == "float16":
        return values.astype(np.float32)
    if dtype == "bfloat16":
        return torch.from_numpy(np.ascontiguousarray(values).view(np.int16)).view(torch.bfloat16).float().numpy()
    return values.astype(np.float32) * scales[..., None]


class DecodedShard:
    """A bf16 or int8 shard read as float32 tokens: `shard[rows]` decodes just those rows."""

    def __init__(self, values: np.ndarray, scales: np.ndarray | None, dtype: str):
        self.values, self.scales, self.dtype = values, scales, dtype
        self.shape = values.shape

    def __len__(self) -> int:
        return len(self.values)

    def __getitem__(self, rows) -> np.ndarray:
        return decode_tokens(self.values[rows], None if self.scales is None else self.scales[rows], self.dtype)


@dataclass
class TokenShard:
    """Shard `index` of one dataset folder: rows [start, stop) of that dataset."""

    folder: Path
    index: int
    start: int
    stop: int
    num_tokens: int
    vision_dim: int
    dtype: str

    @property
    def rows(self) -> int:
        return self.stop - self.start

    def paths(self) -> dict[str, Path]:
        names = ("tokens", "done", "scales") if self.dtype == "int8" else ("tokens", "done")
        return {k: self.folder / f"{k}-{self.index:05d}.npy" for k in names}

    def missing_bytes(self) -> int:
        """Bytes the shard still needs on disk: all of them when new, its unallocated blocks otherwise."""
        # + one byte of done flag per row, and per file one block for the .npy header and the last block's rounding
        full = self.rows * (token_bytes(self.dtype, self.num_tokens, self.vision_dim) + 1) + len(self.paths()) * 4096
        have = sum(p.stat().st_blocks * 512 for p in self.paths().values() if p.is_file())
        return max(0, full - have)

    def is_done(self) -> bool:
        path = self.paths()["done"]
        return path.is_file() and bool(np.load(path, mmap_mode="r").all())

    def done_rows(self) -> int:
        path = self.paths()["done"]
        return int(np.load(path, mmap_mode="r").sum()) if path.is_file() else 0

    def open(self, mode: str) -> dict[str, np.ndarray]:
        """Memory maps of the shard's files; "r+" creates a missing shard, preallocated."""
        paths = self.paths()
        shapes = {"done": ((self.rows,), bool), "scales": ((self.rows, self.num_tokens), np.float32),
                  "tokens": ((self.rows, self.num_tokens, self.vision_dim), _STORED[self.dtype])}
        if mode == "r" or paths["tokens"].is_file():
            for path in paths.values() if mode != "r" else ():
                preallocate(path, path.stat().st_size)  # a shard made sparse by an older run or a failed one
            maps = {k: np.load(p, mmap_mode=mode) for k, p in paths.items()}
            for key, found in maps.items():  # a dataset re-converted, or a manifest of another dtype, since
                shape, dtype = shapes[key]
                if found.shape != shape or found.dtype != np.dtype(dtype):
                    raise ValueError(f"{paths[key]}: holds {found.dtype} {list(found.shape)}, the cache plan needs "
                                     f"{np.dtype(dtype)} {list(shape)}; the dataset or the cache changed since: use another cache folder")
            return maps
        maps = {}
        for key in ("done", "scales", "tokens"):  # done flags first: a tokens file always has its flags beside it
            if key in paths:
                with naming(paths[key]):
                    maps[key] = np.lib.format.open_memmap(paths[key], mode="w+", dtype=shapes[key][1], shape=shapes[key][0])
                preallocate(paths[key], paths[key].stat().st_size)
        return maps

    def reader(self):
        """The shard's tokens for reading: the fp16 memory map itself, or a DecodedShard."""
        maps = self.open("r")
        return maps["tokens"] if self.dtype == "float16" else DecodedShard(maps["tokens"], maps.get("scales"), self.dtype)


def fill_shard(shard: TokenShard, root: Path, video_key: str, episode_index: np.ndarray, timestamp: np.ndarray,
               fps: int, backbone, batch_size: int, bar) -> int:
    """Compute the backbone tokens of the shard's rows not flagged done; returns the number of rows written.
    `episode_index`, `timestamp`: the whole dataset's columns."""
    maps = shard.open("r+")
    tokens, done, scales = maps["tokens"], maps["done"], maps.get("scales")
    if done.all():
        return 0
    rows_of = slice(shard.start, shard.stop)
    written = 0
    for rows, frames in iter_frames(root, video_key, episode_index[rows_of], timestamp[rows_of], batch_size=batch_size, fps=fps):
        pending = ~done[rows]
        if not pending.any():
            continue  # resumed: these rows were written before the kill
        out = backbone(torch.from_numpy(frames)).cpu()[torch.from_numpy(pending)]
        values, scale = encode_tokens(out, shard.dtype)
        if not torch.isfinite(out).all() or (shard.dtype == "float16" and not np.isfinite(values).all()):
            raise ValueError(f"{root}: backbone tokens overflow {shard.dtype} for rows {shard.start + rows[pending][:5]}")
        tokens[rows[pending]] = values
        tokens.flush()  # tokens reach the disk before their done flags do
        if scales is not None:
            scales[rows[pending]] = scale
            scales.flush()
        done[rows[pending]] = True
        done.flush()
        written += int(pending.sum())
        bar.update(int(pending.sum()))
    if not done.all():
        raise ValueError(f"{root}: {int((~done).sum())} rows of shard {shard.index} got no decoded frame")
    return written
