"""`encode_dataset`: plan -> encoder -> resumable latents -> dataset written with LeRobot's tooling.

One writer per work folder (`data.outputs.writer_lock`): a second run for the same --out is refused,
naming the first. The free space is checked before the latents and the copy are written.
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_kepler.data.outputs import check_space, naming, writer_lock
from lerobot_kepler.encode_dataset.encode import compute_latents, encoding_record, load_encoder, read_columns
from lerobot_kepler.encode_dataset.plan import PROG, EncodePlan, make_plan
from lerobot_kepler.encode_dataset.store import LatentStore
from lerobot_kepler.encode_dataset.write import assemble


def encode_dataset(dataset, encoder: str, out, **options) -> Path:
    """Write `out`: the LeRobot dataset at `dataset` plus a Kepler latent feature; options as `make_plan`.

    A run killed midway resumes from its work folder (`EncodePlan.workdir`) when rerun with the same arguments."""
    return run(make_plan(dataset, encoder, out, **options))


def needed_bytes(plan: EncodePlan, rows: int, dim: int) -> int:
    """The copy LeRobot writes (data, and the videos unless dropped) + the latents twice (parts and parquet)."""
    copied = sum(p.stat().st_size for p in plan.dataset.rglob("*")
                 if p.is_file() and not (plan.drop_cameras and "videos" in p.relative_to(plan.dataset).parts))
    return copied + 2 * rows * dim * 4


def run(plan: EncodePlan) -> Path:
    with writer_lock(plan.workdir, PROG):
        model, provenance = load_encoder(plan)
        features = json.loads((plan.dataset / "meta" / "info.json").read_text())["features"]
        episode_index = read_columns(plan.dataset, ["episode_index"], features)["episode_index"]
        check_space(plan.workdir, needed_bytes(plan, len(episode_index), int(model.config.dim)),
                    f"the encoded copy of {plan.dataset}")
        store = LatentStore(plan.workdir / "latents", len(episode_index))
        store.open({**plan.fingerprint(), "weights_sha256": provenance["weights_sha256"]}, discard=plan.overwrite)
        compute_latents(plan, model, store, features)
        latents = store.latents()
        with naming(plan.workdir / "dataset"):  # LeRobot's writer fills the staging copy
            return assemble(plan, latents, episode_index, encoding_record(plan, provenance, latents.shape[1]))


def resume_point(plan: EncodePlan) -> str:
    """How far an interrupted run got, for the one-line Ctrl-C message (encoded rows are kept)."""
    folder = plan.workdir / "latents"
    if not folder.is_dir():
        return ""
    info = json.loads((plan.dataset / "meta" / "info.json").read_text())
    done = int(LatentStore(folder, int(info["total_frames"])).done().sum())
    return f"from row {done} of {info['total_frames']} encoded so far ({plan.workdir})"

