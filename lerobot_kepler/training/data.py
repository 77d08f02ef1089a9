"""Rows of a feature cache as training batches (chunk packets with cached `vision_tokens`).

Row selection implements the trainer's data variants: the group split (train rows only; held-out
rows for monitoring), specialists (a subset of robot types), and a data-budget-matched random subset.
The scene modality's input is one column the datasets declare (`resolve_scene`: `observation.scene_state`
by default where a dataset has it, another column such as `observation.environment_state` only when
named); a dataset without it gives batches whose scene entries are all absent.
`prefetch` runs the gathering of the next batches (memory-map reads, the cast, pinning, the device
copy) on a background thread while the training thread computes.
"""

from __future__ import annotations

import itertools
import json
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar
from collections.abc import Callable, Iterable, Iterator

import numpy as np
import torch

from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.packet import scene_vector
from lerobot_kepler.spec.robots import get_robot
from lerobot_kepler.training.cache.manifest import PACKET_KEYS, read_manifest
from lerobot_kepler.training.cache.reader import open_dataset

SCENE_AUTO, SCENE_OFF = "auto", "none"  # kepler-train --scene-feature: the default, and no scene


def resolve_scene(option: str, roots: list[Path]) -> tuple[str | None, int]:
    """`--scene-feature` -> (the column read as the scene or None, its width S: the encoder's scene_dim).

    "auto": `observation.scene_state` where a dataset declares it, else no scene; "none": no scene; another
    name: that column, which some dataset must declare. S is the widest declaration (narrower ones pad)."""
    if option == SCENE_OFF:
        return None, 0
    feature = kf.SCENE_STATE if option == SCENE_AUTO else option
    widths = []
    for root in roots:
        spec = json.loads((Path(root) / "meta" / "info.json").read_text())["features"].get(feature)
        if spec is not None:
            if len(spec["shape"]) != 1:
                raise ValueError(f"{root}: scene feature {feature} has shape {spec['shape']}; a scene is a vector")
            widths.append(int(spec["shape"][0]))
    if not widths:
        if option == SCENE_AUTO:
            return None, 0
        raise ValueError(f"--scene-feature {feature}: no dataset of {[str(r) for r in roots]} declares it")
    return feature, max(widths)


class CachedRows:
    """All rows of the named cached datasets, concatenated; `batch(rows)` gathers a packet."""

    def __init__(self, cache_dir: str | Path, names: list[str], scene_feature: str | None = None, scene_dim: int = 0):
        manifest = read_manifest(cache_dir)
        self.names = list(names)
        # bf16 and int8 shards decode to float32 (cache.token_shards.DecodedShard): those are never gathered
        # through float16, whose range bf16 tokens may exceed and which would round int8 tokens twice.
        self.float16 = manifest.get("token_dtype", "float16") == "float16"
        self.shard_rows = [manifest["datasets"][n]["shard_rows"] for n in self.names]
        fields, self.tokens = [], []
        for name in self.names:
            f, tokens = open_dataset(cache_dir, name)
            fields.append(f)
            self.tokens.append(tokens)
        self.scene_dim = scene_dim if scene_feature else 0
        if self.scene_dim:  # scene [N, S] and scene_mask [N, S]: padded to S, absent where a dataset has none
            for f in fields:
                f["scene"], f["scene_mask"] = self._scene(f, scene_feature)
        common = set.intersection(*(set(f) for f in fields))
        self.fields = {k: np.concatenate([f[k] for f in fields]) for k in fields[0] if k in common}
        self.dataset_id = np.concatenate([np.full(len(f["held_out"]), i) for i, f in enumerate(fields)])
        self.local_row = np.concatenate([np.arange(len(f["held_out"])) for f in fields])
        self.robot_type = np.concatenate([np.full(len(f["held_out"]), manifest["datasets"][n]["robot_type"])
                                          for n, f in zip(self.names, fields)])

    def __len__(self) -> int:
        return len(self.dataset_id)

    def _scene(self, fields: dict, feature: str) -> tuple[np.ndarray, np.ndarray]:
        n = len(fields["held_out"])
        scene, mask = np.zeros((n, self.scene_dim), np.float32), np.zeros((n, self.scene_dim), bool)
        if feature in fields:
            values, present = scene_vector(fields, feature)
            scene[:, : values.shape[1]], mask[:, : values.shape[1]] = values, present
        return scene, mask

    @property
    def packet_keys(self) -> tuple[str, ...]:
        return (*PACKET_KEYS, "scene", "scene_mask") if self.scene_dim else PACKET_KEYS

    def select(self, held_out: bool, robots: list[str] | None = None) -> np.ndarray:
        """Row indices on one side of the group split, optionally of some robot types only."""
        keep = self.fields["held_out"] == held_out
        if robots:
            for r in robots:
                get_robot(r)  # unknown names fail here with the list of known robots
            keep &= np.isin(self.robot_type, robots)
        return np.flatnonzero(keep)

    def vision_tokens(self, rows: np.ndarray, dtype=np.float32) -> np.ndarray:
        """[len(rows), N_v, D_v] in `dtype` (the cache's float16 for no conversion), read shard by shard in
        ascending order (memory-map friendly)."""
        first = self.tokens[0][0]
        out = np.empty((len(rows), *first.shape[1:]), dtype=dtype)
        ds, local = self.dataset_id[rows], self.local_row[rows]
        for i in np.unique(ds):
            shard_rows = self.shard_rows[i]
            for s in np.unique(local[ds == i] // shard_rows):
                pick = np.flatnonzero((ds == i) & (local // shard_rows == s))
                offsets = local[pick] % shard_rows
                order = np.argsort(offsets)
                out[pick[order]] = self.tokens[i][s][offsets[order]]
        return out

    def batch(self, rows: np.ndarray, device: torch.device | str = "cpu", state_masked: bool = False,
              dtype: torch.dtype = torch.float32, pin: bool = False) -> dict:
        """Packet of `rows`: vision_tokens [B, N_v, D_v] in `dtype` and the packet fields as tensors.

        `state_masked`: the vision-only control, whose motor, ee (and scene) streams are permanently invalid.
        `dtype`: the training step's (engine.step.token_dtype), cast once from the cache's tokens (an fp16
        cache is gathered as fp16, a bf16 or int8 one as its decoded fp32).
        `pin`: gather into page-locked memory and copy to `device` without blocking (a CUDA device)."""
        packet = {k: torch.from_numpy(self.fields[k][rows]) for k in self.packet_keys}
        if dtype == torch.float32 or not self.float16:
            packet["vision_tokens"] = torch.from_numpy(self.vision_tokens(rows)).to(dtype)
        else:
            packet["vision_tokens"] = torch.from_numpy(self.vision_tokens(rows, np.float16)).to(dtype)
        if pin:
            packet = {k: v.pin_memory() for k, v in packet.items()}
        packet = {k: v.to(device, non_blocking=pin) for k, v in packet.items()}
        if state_masked:
            packet["motor_mask"] = torch.zeros_like(packet["motor_mask"])
            packet["ee_mask"] = torch.zeros_like(packet["ee_mask"])
            if "scene_mask" in packet:
                packet["scene_mask"] = torch.zeros_like(packet["scene_mask"])
        return packet


def budget_subset(rows: np.ndarray, budget: int, seed: int) -> np.ndarray:
    """A seeded uniform random subset of `budget` rows (the data-budget-matched control)."""
    if budget > len(rows):
        raise ValueError(f"data budget {budget} exceeds the {len(rows)} available train rows")
    rng = np.random.default_rng([seed, 0xB0D6E7])
    return np.sort(rng.choice(rows, size=budget, replace=False))


def epoch_order(rows: np.ndarray, seed: int, epoch: int) -> np.ndarray:
    """The epoch's shuffled rows, a function of (seed, epoch) only: resuming replays the same order."""
    return np.random.default_rng([seed, epoch]).permutation(rows)


T = TypeVar("T")


def prefetch(gather: Callable[[object], T], items: Iterable, depth: int = 2) -> Iterator[T]:
    """gather(item) for each item, in order, computed up to `depth` items ahead on one background thread.

    The same values in the same order as `map(gather, items)`; closing the iterator early (a break, an
    exception in the training loop) cancels what is queued and waits for the gather in flight."""
    if depth < 1:
        raise ValueError(f"prefetch depth must be >= 1, got {depth}")
    items = iter(items)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kepler-prefetch") as pool:
        pending = deque(pool.submit(gather, item) for item in itertools.islice(items, depth))
        try:
            while pending:
                done = pending.popleft()
                pending.extend(pool.submit(gather, item) for item in itertools.islice(items, 1))
                yield done.result()
        finally:
            for future in pending:
                future.cancel()
