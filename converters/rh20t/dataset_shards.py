"""Write planned scenes into a LeRobotDataset shard, and merge shards with LeRobot's aggregator.

A shard is `<shards>/shard-RRRRR/` (a LeRobotDataset, absent when no scene of the shard converted)
plus `<shards>/shard-RRRRR.json` (its scene reports and sidecar rows). The json is written last
and atomically: it is the shard's completion marker, so an interrupted shard is redone from
scratch and a completed one is kept.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from converters.rh20t.configs import CONFIGS
from converters.rh20t.reader import SceneFileError
from converters.rh20t.scenes import LoadedScene, ScenePlan, load_scene
from converters.rh20t.video import ADAPTIVE_CRF, create_kwargs, scene_crf
from lerobot_kepler.spec import features as kf

# LeRobot (and through it torch) is imported where a dataset is written or merged, so planning,
# argument checks and the CLI's errors do not wait for it.

logger = logging.getLogger(__name__)

SIDECAR = "meta/rh20t_episodes.parquet"
# Episodes LeRobot's metadata keeps in memory before it writes their rows to meta/episodes (its default: 10,
# a parquet flush every 10 episodes): a shard's, so they are written once, at `finalize` (or where LeRobot
# starts a new episodes file). An interrupted shard is redone from scratch, so nothing waits on a flush.
EPISODE_METADATA_BUFFER = 1 << 20


def repo_id_of(cfg: int) -> str:
    return f"local/rh20t_cfg{cfg}"


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    os.replace(tmp, path)


def shard_paths(shards_dir: Path, rank: int) -> tuple[Path, Path]:
    return shards_dir / f"shard-{rank:05d}", shards_dir / f"shard-{rank:05d}.json"


def task_string(plan: ScenePlan) -> str:
    return f"RH20T task_{plan.task:04d}"


def episode_frames(episode, frames: np.ndarray, task: str):
    """The `add_frame` dicts of one episode, in order (frames: the scene's decoded camera frames)."""
    for i, k in enumerate(episode.frame_index):
        yield {
            kf.IMAGE: frames[k],
            kf.STATE: episode.state[i],
            kf.JOINT_VELOCITY: episode.joint_velocity[i],
            kf.TCP_POSE: episode.tcp_pose[i],
            kf.FORCE_TORQUE: episode.force_torque[i],
            kf.EE_WINDOW: episode.ee_window[i],
            kf.EE_WINDOW_MASK: episode.ee_window_mask[i],
            kf.EE_WINDOW_DT_MS: episode.ee_window_dt_ms[i],
            kf.SOURCE_TIMESTAMP_MS: episode.source_timestamp_ms[i : i + 1],
            kf.ACTION: episode.action[i],
            "task": task,
        }


def _sidecar_rows(plan: ScenePlan, loaded: LoadedScene) -> list[dict]:
    return [
        {
            "scene_folder": plan.name,
            "cfg": plan.cfg,
            "task": plan.task,
            "user": plan.user,
            "scene": plan.scene,
            "camera_serial": loaded.camera,
            "segment": ep.segment,
            "rating": loaded.rating,
            "num_frames": len(ep),
            "first_source_timestamp_ms": int(ep.source_timestamp_ms[0]),
            "last_source_timestamp_ms": int(ep.source_timestamp_ms[-1]),
        }
        for ep in loaded.episodes
    ]


def skipped_report(plan: ScenePlan, reason: str, detail: str) -> dict:
    return {"scene": plan.name, "cfg": plan.cfg, "status": "skipped", "reason": reason, "detail": detail}


def _load_or_skip(plan: ScenePlan, size: tuple[int, int], encoder: str) -> LoadedScene | dict:
    """The loaded scene (with its video CRF where `encoder` chooses one per scene), or the report of why
    it is skipped."""
    if plan.skip_reason is not None:
        return skipped_report(plan, plan.skip_reason, plan.detail)
    try:
        loaded = load_scene(plan, size)
        if encoder in ADAPTIVE_CRF:
            loaded.video_crf = scene_crf(loaded.frames)
        return loaded
    except SceneFileError as err:
        return skipped_report(plan, err.reason, str(err))
    except Exception as err:  # malformed input the reader did not foresee: skip, never stop the run
        logger.exception("unexpected error reading %s", plan.path)
        return skipped_report(plan, "unexpected_error", f"{plan.path}: {type(err).__name__}: {err}")


def _prefetched(plans: list[ScenePlan], size: tuple[int, int], encoder: str):
    """(plan, loaded scene or skip report) in order; scene i+1 is read (and its CRF probed) in a background
    thread while the caller writes scene i (decoding and encoding release the GIL while the writer waits
    on its encoder)."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(_load_or_skip, plans[0], size, encoder) if plans else None
        for i, plan in enumerate(plans):
            current = pending
            pending = pool.submit(_load_or_skip, plans[i + 1], size, encoder) if i + 1 < len(plans) else None
            yield plan, current.result()


def write_shard(plans: list[ScenePlan], shards_dir: Path, rank: int, cfg: int, fps: int, size: tuple[int, int], encoder: str) -> dict:
    """Convert `plans` (in order) into shard `rank`; returns (and stores) its result json."""
    root, marker = shard_paths(shards_dir, rank)
    if marker.is_file():
        return json.loads(marker.read_text())
    shutil.rmtree(root, ignore_errors=True)  # an interrupted attempt: start over
    shards_dir.mkdir(parents=True, exist_ok=True)
    from converters.rh20t.streaming import ConverterDataset

    dataset = None
    reports, rows = [], []
    for plan, loaded in tqdm(_prefetched(plans, size, encoder), total=len(plans), desc=f"rh20t cfg{cfg} shard {rank}", leave=False):
        if isinstance(loaded, dict):  # a skipped scene's report
            reports.append(loaded)
            continue
        if dataset is None:
            dataset = ConverterDataset.create(
                repo_id_of(cfg), fps, kf.converted_features(size[1], size[0]), root=root,
                robot_type=CONFIGS[cfg].robot_type, video_backend="pyav", metadata_buffer_size=EPISODE_METADATA_BUFFER,
                **create_kwargs(encoder),
            )
        task = task_string(plan)
        for episode in loaded.episodes:
            dataset.add_episode(episode_frames(episode, loaded.frames, task), crf=loaded.video_crf)
        rows.extend(_sidecar_rows(plan, loaded))
        reports.append({
            "scene": plan.name, "cfg": plan.cfg, "status": "converted", "camera": loaded.camera,
            "episodes": len(loaded.episodes), "frames": int(sum(len(e) for e in loaded.episodes)),
            "repairs": loaded.repairs, "dropped_ticks": loaded.dropped_ticks,
            **({} if loaded.video_crf is None else {"video_crf": loaded.video_crf}),
        })
    if dataset is not None:
        dataset.finalize()
    result = {"rank": rank, "has_dataset": dataset is not None, "scenes": reports, "episodes": rows}
    write_json_atomic(marker, result)
    return result


@contextmanager
def _multidim_safe_data_writes(schema: pa.Schema):
    """Work around a LeRobot 0.6.1 bug: `aggregate_data` re-writes data files through
    `pa.Table.from_pandas`, which fails on 2-D features (our (13, 13) ee_window is read back by
    pandas as a `datasets` array extension column). While aggregating, array cells are turned into
    nested lists and written with the shards' own arrow schema; values are unchanged
    (tests/converters/test_parallel.py checks the merge against a single-worker conversion)."""
    import lerobot.datasets.aggregate as lerobot_aggregate
    from lerobot.datasets.io_utils import write_table_one_row_group_per_episode

    original = lerobot_aggregate.to_parquet_one_row_group_per_episode

    def to_parquet(df: pd.DataFrame, path: Path) -> None:
        df = df.copy()
        for name in df.columns:
            first = df[name].iloc[0] if len(df) else None
            if isinstance(first, np.ndarray) and first.ndim > 1:
                df[name] = pd.Series([cell.tolist() for cell in df[name]], dtype=object, index=df.index)
        write_table_one_row_group_per_episode(pa.Table.from_pandas(df, schema=schema, preserve_index=False), path)

    lerobot_aggregate.to_parquet_one_row_group_per_episode = to_parquet
    try:
        yield
    finally:
        lerobot_aggregate.to_parquet_one_row_group_per_episode = original


def merge_shards(shards_dir: Path, results: list[dict], cfg: int, dest: Path) -> list[dict]:
    """Assemble shard datasets (in rank order) into `dest`; returns the sidecar rows in episode order.

    One non-empty shard is moved as is; several are merged with `aggregate_datasets`."""
    with_data = [r for r in sorted(results, key=lambda r: r["rank"]) if r["has_dataset"]]
    roots = [shard_paths(shards_dir, r["rank"])[0] for r in with_data]
    shutil.rmtree(dest, ignore_errors=True)
    if len(roots) == 1:
        shutil.move(str(roots[0]), str(dest))
    elif roots:
        from lerobot.datasets.aggregate import aggregate_datasets

        schema = pq.read_schema(next((roots[0] / "data").rglob("*.parquet")))
        with _multidim_safe_data_writes(schema):
            aggregate_datasets([repo_id_of(cfg)] * len(roots), repo_id_of(cfg), roots=roots, aggr_root=dest,
                               concatenate_data=False)
    rows = [row for r in with_data for row in r["episodes"]]
    if roots:
        sidecar = pd.DataFrame(rows)
        sidecar.insert(0, "episode_index", np.arange(len(rows), dtype=np.int64))
        sidecar["rating"] = sidecar["rating"].astype("Int64")  # nullable: metadata may lack it
        sidecar.to_parquet(dest / SIDECAR, index=False)
    return rows
