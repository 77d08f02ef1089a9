"""Datasets to probe: discovery, per-row numeric columns, and the group-held-out split.

Split rules (paper, "Splits and filtering"):
- Converted RH20T datasets carry meta/rh20t_episodes.parquet (episode_index -> cfg, task, user,
  scene). A row is held out when its (cfg, task, user) group is marked held out in `splits.csv`
  (columns cfg, task, user, split; default: the splits.csv in the dataset folder's parent).
  `split` values "train" train; "val", "validation" validate; "test", "heldout", "held_out", "eval" test.
  Validation and test rows are both held out (no training stage sees them, `held_out`); `validation`
  marks the validation ones, on which every choice is made (the probe's `score_on="val"`).
- Any LeRobot dataset may instead have an episode split: a `splits.csv` with columns dataset,
  episode_index, split (and optionally group_key, the cluster of the bootstrap; default the episode),
  as converters.metaworld writes. Its rows for the dataset (by folder name) must cover every episode.
- Any other LeRobot dataset (or one without a splits file): rows are grouped by `group_key`
  (default `episode_index`, any per-row column works, e.g. `task_index`) and a group is test / validation
  / train by the split hash of "<dataset>/<key>=<value>" (lerobot_kepler.spec.split_hash, the converter's
  rule): deterministic, and stable when groups are added. At least one group is train and one held out.
  A converted dataset whose splits.csv is missing is grouped by its sidecar's (cfg, task, user)
  instead, so near-duplicate episodes of one group never straddle the split.
- Falling back to a hash split, and a split that leaves no held-out rows, are logged as warnings.

meta/info.json's fps must agree (within FPS_TOLERANCE) with the frame rate of the timestamps and of the
first video file of every camera: frames are looked up by timestamp, so a wrong fps reads wrong frames.
"""

from __future__ import annotations

import hashlib
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_kepler.spec.robots import RobotSchema, get_robot, known_robots
from lerobot_kepler.spec.split_hash import split_of_hash, unit_hash

logger = logging.getLogger(__name__)

EPISODES_META = "meta/rh20t_episodes.parquet"
SPLITS_FILE = "splits.csv"
TRAIN_LABELS = {"train"}
VAL_LABELS = {"val", "validation"}
TEST_LABELS = {"test", "heldout", "held_out", "eval"}
HELD_OUT_LABELS = VAL_LABELS | TEST_LABELS
GROUP_COLUMNS = ("cfg", "task", "user")
EPISODE_SPLIT_COLUMNS = ("dataset", "episode_index", "split")
FPS_TOLERANCE = 0.02  # relative: 29.97 vs 30 passes, 10 vs 15 does not


@dataclass
class ProbeDataset:
    """One dataset's rows: numeric columns [N, ...], group labels, held-out mask (validation or test:
    never trained on), validation mask (the held-out rows choices are made on), robot schema."""

    root: Path
    robot_type: str
    robot: RobotSchema | None  # None for a robot type without a Kepler schema (generic targets only)
    fps: int
    columns: dict[str, np.ndarray]
    group: np.ndarray  # [N] str, the unit of the split and of the cluster bootstrap
    held_out: np.ndarray  # [N] bool
    split_source: str
    video_keys: list[str] = field(default_factory=list)
    validation: np.ndarray | None = None  # [N] bool, a subset of held_out; None = no validation rows

    def __post_init__(self):
        if self.validation is None:
            self.validation = np.zeros(len(self.held_out), dtype=bool)
        if (self.validation & ~self.held_out).any():
            raise ValueError(f"{self.root}: a validation row must be held out")

    @property
    def test(self) -> np.ndarray:
        """[N] bool: the held-out rows that are not validation, read once per reported table."""
        return self.held_out & ~self.validation

    @property
    def name(self) -> str:
        return self.root.name

    @property
    def episode_index(self) -> np.ndarray:
        return self.columns["episode_index"]

    @property
    def frame_index(self) -> np.ndarray:
        return self.columns["frame_index"]

    @property
    def scene(self) -> np.ndarray:
        """[N] episode identity unique across datasets ("<dataset>/<episode_index>")."""
        return np.char.add(f"{self.name}/", self.episode_index.astype(str))

    def __len__(self) -> int:
        return len(self.held_out)


def find_datasets(paths) -> list[Path]:
    """Each path is a LeRobot dataset folder (has meta/info.json) or a folder of them."""
    found = []
    for raw in paths:
        path = Path(raw)
        if (path / "meta" / "info.json").is_file():
            found.append(path)
            continue
        children = sorted(p for p in path.iterdir() if (p / "meta" / "info.json").is_file()) if path.is_dir() else []
        if not children:
            raise FileNotFoundError(f"{path}: neither a LeRobot dataset (meta/info.json) nor a folder of them")
        found.extend(children)
    return found


def _id(value) -> int | str:
    """Normalise a split key: "cfg3", "0003", 3 and "task_0003" all become 3."""
    digits = re.findall(r"\d+", str(value))
    return int(digits[-1]) if digits else str(value).strip()


def read_splits(path: Path) -> dict[tuple, str]:
    """splits.csv -> {(cfg, task, user): "train" | "val" | "test"}."""
    try:
        table = pd.read_csv(path)
    except (OSError, pd.errors.ParserError) as err:
        raise ValueError(f"{path}: cannot read split file ({err})") from err
    missing = [c for c in (*GROUP_COLUMNS, "split") if c not in table.columns]
    if missing:
        raise ValueError(f"{path}: split file lacks columns {missing} (needs cfg, task, user, split)")
    return {tuple(_id(getattr(row, c)) for c in GROUP_COLUMNS): _split_label(path, row.split)
            for row in table.itertuples(index=False)}


def _split_label(path: Path, value) -> str:
    """A split label -> "train", "val" or "test"; a label outside the known ones is named."""
    label = str(value).strip().lower()
    if label not in TRAIN_LABELS | HELD_OUT_LABELS:
        raise ValueError(f"{path}: unknown split {value!r}; use one of {sorted(TRAIN_LABELS | HELD_OUT_LABELS)}")
    return "train" if label in TRAIN_LABELS else "val" if label in VAL_LABELS else "test"


def _roles(labels) -> tuple[np.ndarray, np.ndarray]:
    """Per-row "train" / "val" / "test" -> (held_out [N] bool, validation [N] bool)."""
    labels = np.asarray(labels, dtype=str)
    return labels != "train", labels == "val"


def is_episode_split(path: Path) -> bool:
    """Whether `path` is an episode split file (its header has EPISODE_SPLIT_COLUMNS)."""
    try:
        header = pd.read_csv(path, nrows=0).columns
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        raise ValueError(f"{path}: cannot read split file ({err})") from err
    return set(EPISODE_SPLIT_COLUMNS) <= set(header)


def _episode_split(root: Path, episode_index: np.ndarray, split_file: Path) -> tuple[np.ndarray, np.ndarray]:
    """(group labels [N], split labels [N]) from an episode split file's rows for dataset `root.name`."""
    table = pd.read_csv(split_file)
    table = table[table["dataset"].astype(str) == root.name]
    if table.empty:
        raise ValueError(f"{split_file}: no rows for dataset {root.name!r} (column dataset)")
    held = {int(r.episode_index): _split_label(split_file, r.split) for r in table.itertuples()}
    groups = dict(zip(table["episode_index"].astype(int), table["group_key"].astype(str))) if "group_key" in table else {}
    episodes = episode_index.reshape(len(episode_index), -1)[:, 0].astype(int)
    if missing := sorted(set(episodes.tolist()) - set(held)):
        raise ValueError(f"{split_file}: no split for episode_index {missing[:5]} of {root}")
    if extra := sorted(set(held) - set(episodes.tolist())):  # a split of another recording of this name?
        logger.warning("WARNING: %s: names episode_index %s of dataset %r, which %s does not have (%d such rows)",
                       split_file, extra[:5], root.name, root, len(extra))
    group = np.array([groups.get(e, f"episode_index={e}") for e in episodes])
    return group, np.array([held[e] for e in episodes])


def hash_split(dataset_name: str, group_key: str, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic group split of rows by `values` -> (group labels [N] str, split labels [N] str)."""
    groups = np.array([f"{group_key}={v}" for v in values])
    unique = np.unique(groups)
    score = {g: unit_hash(f"{dataset_name}/{g}") for g in unique}
    role = {g: split_of_hash(score[g]) for g in unique}
    if len(unique) >= 2 and all(r == "train" for r in role.values()):
        role[min(unique, key=score.get)] = "test"
    if len(unique) >= 2 and all(r != "train" for r in role.values()):
        role[max(unique, key=score.get)] = "train"
    return groups, np.array([role[g] for g in groups])


def _sidecar_keys(root: Path, episode_index: np.ndarray) -> dict[int, tuple]:
    """{episode_index: (cfg, task, user)} from the converter's sidecar, covering every row's episode."""
    meta_path = root / EPISODES_META
    try:
        episodes = pd.read_parquet(meta_path)
    except Exception as err:  # pyarrow raises its own error types for a damaged file
        raise ValueError(f"{meta_path}: unreadable episode sidecar ({type(err).__name__}: {err})") from err
    missing = [c for c in ("episode_index", *GROUP_COLUMNS) if c not in episodes.columns]
    if missing:
        raise ValueError(f"{meta_path}: lacks columns {missing}")
    key_of = {int(r.episode_index): tuple(_id(getattr(r, c)) for c in GROUP_COLUMNS) for r in episodes.itertuples()}
    unknown_eps = sorted(set(np.unique(episode_index).tolist()) - set(key_of))
    if unknown_eps:
        raise ValueError(f"{meta_path}: no entry for episode_index {unknown_eps[:5]}")
    return key_of


def _rh20t_split(root: Path, episode_index: np.ndarray, split_file: Path):
    key_of = _sidecar_keys(root, episode_index)
    splits = read_splits(split_file)
    absent = sorted({key_of[e] for e in np.unique(episode_index).tolist()} - set(splits), key=str)
    if absent:
        raise ValueError(f"{split_file}: no split for (cfg, task, user) groups {absent[:5]} of {root}")
    keys = [key_of[int(e)] for e in episode_index]
    groups = np.array([f"cfg{c}/task{t}/user{u}" for c, t, u in keys])
    return groups, np.array([splits[k] for k in keys])


def _damaged_file(root: Path) -> Path | None:
    """The first data or metadata parquet file of `root` whose footer pyarrow cannot read, if any."""
    import pyarrow.parquet as pq

    for path in sorted(root.glob("**/*.parquet")):
        try:
            pq.read_metadata(path)
        except Exception:  # pyarrow's ArrowInvalid and OSError for a truncated or garbled file
            return path
    return None


def _rate_disagrees(rate: float, fps: float) -> bool:
    return abs(rate - fps) > FPS_TOLERANCE * fps


def check_fps(root: Path, fps: float, columns: dict, video_keys: list[str]) -> None:
    """ValueError naming meta/info.json's fps and the rate it disagrees with (see module docstring)."""
    import av

    info = root / "meta" / "info.json"
    if "timestamp" in columns and "episode_index" in columns:
        ts, ep = columns["timestamp"].reshape(-1).astype(np.float64), columns["episode_index"].reshape(-1)
        steps = np.diff(ts)[np.diff(ep) == 0]
        steps = steps[steps > 0]
        if len(steps) and _rate_disagrees(1.0 / float(np.median(steps)), fps):
            raise ValueError(f"{info}: fps {fps:g} disagrees with the timestamps, which step at "
                             f"{1.0 / float(np.median(steps)):.4g} fps (median step {float(np.median(steps)):.4g} s)")
    for key in video_keys:
        videos = sorted((root / "videos" / key).glob("**/*.mp4"))
        if not videos:
            continue
        try:
            with av.open(str(videos[0])) as container:
                rate = container.streams.video[0].average_rate
        except (av.FFmpegError, IndexError, OSError):
            continue  # an unreadable video is named by the frame reader, with its own message
        if rate and _rate_disagrees(float(rate), fps):
            raise ValueError(f"{info}: fps {fps:g} disagrees with {videos[0]}, which runs at {float(rate):.4g} fps")


def check_finite(ds: LeRobotDataset, columns: dict[str, np.ndarray]) -> None:
    """ValueError naming the data file, column and first row (episode, frame) of a NaN or inf, so a probe
    or a training run stops at load instead of after extracting every feature."""
    for key, values in columns.items():
        if not np.issubdtype(values.dtype, np.floating):
            continue
        bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            episode = int(columns["episode_index"].reshape(-1)[row]) if "episode_index" in columns else None
            frame = int(columns["frame_index"].reshape(-1)[row]) if "frame_index" in columns else None
            where = ds.root / ds.meta.get_data_file_path(episode) if episode is not None else ds.root / "data"
            raise ValueError(f"{where}: column {key!r} holds {int(bad.sum())} rows with NaN or inf; the first is row {row} "
                             f"(episode_index {episode}, frame_index {frame})")


def split_fingerprint(root: str | Path) -> str:
    """sha256 of what decides the default split of `root` (its parent's splits.csv, if any, and whether it
    has the RH20T sidecar): a cache whose rows were split under another fingerprint re-reads the split."""
    root = Path(root)
    split_file = root.parent / SPLITS_FILE
    digest = hashlib.sha256(split_file.read_bytes() if split_file.is_file() else b"no split file")
    digest.update(b"sidecar" if (root / EPISODES_META).is_file() else b"no sidecar")
    return digest.hexdigest()


def load_dataset(root, split: str | Path | None = None, group_key: str = "episode_index") -> ProbeDataset:
    """Read one dataset's numeric columns and assign its split (see module docstring)."""
    root = Path(root)
    try:
        ds = LeRobotDataset(f"local/{root.name}", root=root, video_backend="pyav")
    except Exception as err:  # LeRobot / datasets / pyarrow raise their own types: name the damaged file
        raise ValueError(f"{_damaged_file(root) or root}: cannot read this LeRobot dataset ({type(err).__name__}: {err})") from err
    robot_type = ds.meta.robot_type or "unknown"
    robot = get_robot(robot_type) if robot_type in known_robots() else None
    numeric = [k for k, spec in ds.features.items() if spec["dtype"] not in ("video", "image", "string")]
    table = ds.hf_dataset.with_format("numpy").select_columns(numeric)[:]
    columns = {k: np.asarray(table[k]) for k in numeric}
    check_fps(root, float(ds.fps), columns, list(ds.meta.video_keys))
    check_finite(ds, columns)
    split_file = Path(split) if split else root.parent / SPLITS_FILE
    if split and not split_file.is_file():
        raise FileNotFoundError(f"{split_file}: split file not found")
    if split_file.is_file() and is_episode_split(split_file):
        group, labels = _episode_split(root, columns["episode_index"], split_file)
        source = str(split_file)
    elif (root / EPISODES_META).is_file() and split_file.is_file():
        group, labels = _rh20t_split(root, columns["episode_index"], split_file)
        source = str(split_file)
    else:
        if split:
            raise FileNotFoundError(f"{split_file} given as split: not an episode split (columns {', '.join(EPISODE_SPLIT_COLUMNS)}), "
                                    f"and {root / EPISODES_META} for its (cfg, task, user) groups is missing")
        if group_key not in columns:
            raise ValueError(f"{root}: group key {group_key!r} is not a per-row column ({sorted(columns)})")
        if (root / EPISODES_META).is_file():  # a converted dataset: its (cfg, task, user) groups, not episodes
            key_of = _sidecar_keys(root, columns["episode_index"])
            values = np.array(["cfg{}/task{}/user{}".format(*key_of[int(e)]) for e in columns["episode_index"]])
            group, labels = hash_split(root.name, "group", values)
            source = "hash(cfg, task, user)"
        else:
            group, labels = hash_split(root.name, group_key, columns[group_key].reshape(len(columns[group_key]), -1)[:, 0])
            source = f"hash({group_key})"
        logger.warning("WARNING: %s: no split file (%s not found); held-out rows come from a %s split instead "
                       "(pass --split to use a splits.csv)", root, split_file, source)
    held_out, validation = _roles(labels)
    if not held_out.any():
        logger.warning("WARNING: %s: the split (%s) leaves no held-out rows; held-out metrics will be empty", root, source)
    return ProbeDataset(root, robot_type, robot, int(ds.fps), columns, group, held_out, source, list(ds.meta.video_keys), validation)
