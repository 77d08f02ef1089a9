"""`encode_dataset`: plan -> encoder -> resumable latents -> dataset written with LeRobot's tooling.

One writer per work folder (`data.outputs.writer_lock`): a second run for the same --out is refused,
naming the first. The free space is checked before the latents and the copy are written.

Under torchrun (RANK, WORLD_SIZE) the ranks split the rows' shards (`encode.compute_latents`): rank 0
holds the lock, starts the latent store and, once every rank is done, writes the dataset, equal to the
one-process one. A failure on any rank stops every rank (`data.shards.on_all_ranks`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from datetime import timedelta
from pathlib import Path

from lerobot_kepler.data.outputs import check_space, naming, writer_lock
from lerobot_kepler.data.shards import launch_rank, on_all_ranks, process_group
from lerobot_kepler.encode_dataset.encode import compute_latents, encoding_record, load_encoder, read_columns
from lerobot_kepler.encode_dataset.plan import PROG, EncodePlan, check_encoder, make_plan
from lerobot_kepler.encode_dataset.store import LatentStore
from lerobot_kepler.encode_dataset.write import assemble, column_specs

# The ranks wait for the slowest one's shards and for rank 0's writing of the dataset: hours on a large one.
COLLECTIVE_TIMEOUT = timedelta(hours=12)


def encode_dataset(dataset, encoder: str, out, **options) -> Path:
    """Write `out`: the LeRobot dataset at `dataset` plus a Kepler latent feature; options as `make_plan`.

    A run killed midway resumes from its work folder (`EncodePlan.workdir`) when rerun with the same arguments."""
    return run(make_plan(dataset, encoder, out, **options))


def needed_bytes(plan: EncodePlan, rows: int, specs: dict[str, dict]) -> int:
    """The copy LeRobot writes (data, and the videos unless dropped) + the new float32 columns of `specs`
    (`column_specs`) twice (parts and parquet)."""
    copied = sum(p.stat().st_size for p in plan.dataset.rglob("*")
                 if p.is_file() and not (plan.drop_cameras and "videos" in p.relative_to(plan.dataset).parts))
    floats = sum(math.prod(spec["shape"]) for spec in specs.values())
    return copied + 2 * rows * floats * 4


def run(plan: EncodePlan) -> Path:
    rank, world = launch_rank()
    if world > 1 and plan.device == "cuda":  # one GPU per rank of the node
        plan = dataclasses.replace(plan, device=f"cuda:{os.environ.get('LOCAL_RANK', '0')}")
    with process_group(world, COLLECTIVE_TIMEOUT), contextlib.ExitStack() as lock:
        def start():
            if rank == 0:
                lock.enter_context(writer_lock(plan.workdir, PROG))
            model, provenance = load_encoder(plan)
            check_encoder(plan, model)
            features = json.loads((plan.dataset / "meta" / "info.json").read_text())["features"]
            episode_index = read_columns(plan.dataset, ["episode_index"], features)["episode_index"]
            if rank == 0:  # one process checks the room and starts (or discards) the store
                check_space(plan.workdir, needed_bytes(plan, len(episode_index), column_specs(plan, model.config)),
                            f"the encoded copy of {plan.dataset}")
                LatentStore(plan.workdir / "latents", len(episode_index)).open(
                    {**plan.fingerprint(), "weights_sha256": provenance["weights_sha256"]}, discard=plan.overwrite)
            return model, provenance, features, episode_index

        model, provenance, features, episode_index = on_all_ranks(world, start)
        store = LatentStore(plan.workdir / "latents", len(episode_index))  # after rank 0 opened it
        on_all_ranks(world, lambda: compute_latents(plan, model, store, features, rank, world))

        def finish() -> None:
            if rank == 0:
                stored, specs = store.columns(), column_specs(plan, model.config)
                stored[plan.feature] = stored.pop("latent")
                columns = {feature: (stored[feature], spec) for feature, spec in specs.items()}
                with naming(plan.workdir / "dataset"):  # LeRobot's writer fills the staging copy
                    assemble(plan, columns, episode_index, encoding_record(plan, provenance, int(model.config.dim)))

        on_all_ranks(world, finish)
    return plan.out


def resume_point(plan: EncodePlan) -> str:
    """How far an interrupted run got, for the one-line Ctrl-C message (encoded rows are kept)."""
    folder = plan.workdir / "latents"
    if not folder.is_dir():
        return ""
    info = json.loads((plan.dataset / "meta" / "info.json").read_text())
    done = int(LatentStore(folder, int(info["total_frames"])).done().sum())
    return f"from row {done} of {info['total_frames']} encoded so far ({plan.workdir})"
