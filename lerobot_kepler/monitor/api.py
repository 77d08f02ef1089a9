"""Invalid-state monitor API: `calibrate`, `score_dataset`, `evaluate` (the `kepler-monitor` commands).

- calibrate: score the held-out rows of valid data (never train rows: the encoder was fit on them)
  and keep, per robot and score, the distribution summary and the threshold at a chosen false-alarm
  rate (the (1 - rate) quantile of valid scores).
- score_dataset: per-row scores of a dataset (all rows or some episodes), flagged against a calibration.
- evaluate: corrupt held-out frames (monitor.corrupt), AUROC of the combined score per corruption and
  robot with a cluster-bootstrap interval over held-out groups, against the same monitor built on the
  untrained encoder; writes results.json, results.md and roc_<corruption>.png.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from lerobot_kepler.data.datasets import ProbeDataset, find_datasets, load_dataset
from lerobot_kepler.bootstrap import statistic_replicates, summarise
from lerobot_kepler.monitor.corrupt import observed_ranges, out_of_range, scene_swap
from lerobot_kepler.monitor.data import state_columns
from lerobot_kepler.monitor.figures import roc_figure
from lerobot_kepler.monitor.run import score_rows
from lerobot_kepler.monitor.surprise import SCORES, SurpriseMonitor

CORRUPTIONS = ("out_of_range", "scene_swap")
DEFAULT_FALSE_ALARM_RATE = 0.01
RESULTS = "results.json"


def load_datasets(paths) -> list[ProbeDataset]:
    return [load_dataset(p) for p in find_datasets(paths)]


# ---- calibrate ----------------------------------------------------------------------------------
def calibration_rows(data: ProbeDataset) -> np.ndarray:
    """The rows a calibration may use: held-out groups only."""
    return np.flatnonzero(data.held_out)


def calibration_stats(scores: dict[str, np.ndarray], false_alarm_rate: float) -> dict:
    """{score: {n, mean, std, q50, q95, q99, threshold}} of valid scores; threshold at `false_alarm_rate`."""
    out = {}
    for name, values in scores.items():
        values = values[np.isfinite(values)]
        if len(values) == 0:
            continue
        q50, q95, q99, threshold = np.quantile(values, [0.5, 0.95, 0.99, 1.0 - false_alarm_rate])
        out[name] = {"n": int(len(values)), "mean": float(values.mean()), "std": float(values.std()),
                     "q50": float(q50), "q95": float(q95), "q99": float(q99), "threshold": float(threshold)}
    return out


def calibrate(monitor: SurpriseMonitor, datasets: list[ProbeDataset], false_alarm_rate: float = DEFAULT_FALSE_ALARM_RATE,
              progress: bool = True) -> dict:
    """Per-robot score statistics and thresholds from the held-out rows of valid data."""
    if not 0.0 < false_alarm_rate < 1.0:
        raise ValueError(f"false_alarm_rate must be within (0, 1), got {false_alarm_rate}")
    by_robot: dict[str, list[dict]] = {}
    for data in datasets:
        rows = calibration_rows(data)
        columns = state_columns(data)
        valid = {k: v[rows] for k, v in columns.items()}
        by_robot.setdefault(data.robot.name, []).append(score_rows(monitor, data, rows, {"valid": valid}, progress=progress)["valid"])
    robots = {}
    for robot, parts in by_robot.items():
        robots[robot] = calibration_stats({s: np.concatenate([p[s] for p in parts]) for s in SCORES}, false_alarm_rate)
    return {"encoder": monitor.name, "false_alarm_rate": false_alarm_rate, "rows": "held-out groups of valid data",
            "datasets": [str(d.root) for d in datasets], "robots": robots}


# ---- score --------------------------------------------------------------------------------------
def score_dataset(monitor: SurpriseMonitor, data: ProbeDataset, episodes: list[int] | None = None,
                  calibration: dict | None = None, progress: bool = True) -> pd.DataFrame:
    """One row per frame: episode_index, frame_index, held_out, each score, and (with a calibration)
    `flagged` = combined score above the robot's threshold."""
    rows = np.arange(len(data)) if episodes is None else np.flatnonzero(np.isin(data.episode_index, episodes))
    if episodes is not None and len(rows) == 0:
        raise ValueError(f"{data.root}: no rows for episodes {episodes}")
    columns = state_columns(data)
    scores = score_rows(monitor, data, rows, {"s": {k: v[rows] for k, v in columns.items()}}, progress=progress)["s"]
    table = pd.DataFrame({"episode_index": data.episode_index[rows].reshape(-1), "frame_index": data.frame_index[rows].reshape(-1),
                          "held_out": data.held_out[rows], **{f"score_{s}": scores[s] for s in SCORES}})
    if calibration is not None:
        stats = calibration["robots"].get(data.robot.name)
        if stats is None:
            raise ValueError(f"calibration has no robot {data.robot.name!r} (it has {sorted(calibration['robots'])})")
        table["flagged"] = table["score_combined"] > stats["combined"]["threshold"]
    return table


# ---- evaluate -----------------------------------------------------------------------------------
def _corrupted(datasets: list[ProbeDataset], seed: int) -> list[dict]:
    """Per dataset: held-out rows and the valid / out_of_range / scene_swap state of those rows."""
    columns = [state_columns(d) for d in datasets]
    prepared = []
    for i, data in enumerate(datasets):
        same = [j for j, d in enumerate(datasets) if d.robot.name == data.robot.name]
        pooled = {k: np.concatenate([columns[j][k] for j in same]) for k in columns[i]}
        # Donors: held-out rows of the robot's other scenes. Train rows would be a confound: the encoder
        # was fit on their states, so they score lower than the valid held-out frames they are compared with.
        held = [np.flatnonzero(datasets[j].held_out) for j in same]
        donors = {k: np.concatenate([columns[j][k][h] for j, h in zip(same, held)]) for k in columns[i]}
        donor_scenes = np.concatenate([datasets[j].scene[h] for j, h in zip(same, held)])
        rng = np.random.default_rng([seed, i])
        rows = np.flatnonzero(data.held_out)
        variants = {"valid": {k: v[rows] for k, v in columns[i].items()}}
        variants["out_of_range"], kinds = out_of_range(columns[i], rows, data.robot, observed_ranges(pooled), rng)
        swapped = scene_swap(columns[i], rows, data.scene, donors, donor_scenes, rng)
        if swapped is not None:
            variants["scene_swap"] = swapped
        prepared.append({"data": data, "rows": rows, "variants": variants, "kinds": kinds})
    return prepared


def _clusters(groups: np.ndarray, scenes: np.ndarray) -> tuple[np.ndarray, str]:
    """Bootstrap clusters: the held-out split groups, or scenes (episodes) when there are fewer than two groups."""
    return (groups, "group") if len(np.unique(groups)) >= 2 else (scenes, "episode")


def _auroc_record(valid: dict, corrupt: dict, groups: np.ndarray, n_boot: int, seed: int) -> dict:
    labels = np.r_[np.zeros(len(groups)), np.ones(len(groups))]
    both = np.r_[groups, groups]
    combined = np.r_[valid["combined"], corrupt["combined"]]
    point = float(roc_auc_score(labels, combined))
    if len(np.unique(groups)) >= 2:
        reps = statistic_replicates(both, lambda idx: roc_auc_score(labels[idx], combined[idx]), n_boot, seed)
        interval = summarise(point, reps)
    else:
        interval = {"se": float("nan"), "ci_low": float("nan"), "ci_high": float("nan")}
    by_score = {}
    for k in SCORES[:-1]:  # each score on the frames that have it (no ee scores without a F/T sensor)
        values = np.r_[valid[k], corrupt[k]]
        has = np.isfinite(values)
        if len(np.unique(labels[has])) == 2:
            by_score[k] = float(roc_auc_score(labels[has], values[has]))
    return {"value": point, **interval, "by_score": by_score}


def evaluate(encoder: str | Path, datasets, out: str | Path, seed: int = 0, n_boot: int = 500, overwrite: bool = False,
             control: bool = True, progress: bool = True) -> list[dict]:
    """Corrupt held-out frames two ways and report the monitor's AUROC (see the module docstring)."""
    out = Path(out)
    if (out / RESULTS).exists() and not overwrite:
        raise FileExistsError(f"{out / RESULTS} exists; pass overwrite=True (--overwrite) to replace it")
    monitors = {"kepler": SurpriseMonitor.from_pretrained(encoder)}
    if control:
        monitors["untrained"] = monitors["kepler"].untrained(seed=seed)  # shares the backbone: one forward pass
    loaded = load_datasets(datasets) if not all(isinstance(d, ProbeDataset) for d in datasets) else list(datasets)
    for data in loaded:
        state_columns(data)  # bad input fails here, before any frame is decoded
    prepared = _corrupted(loaded, seed)
    per_dataset = [score_rows(monitors, p["data"], p["rows"], p["variants"], progress=progress) for p in prepared]
    scores = {m: [d[m] for d in per_dataset] for m in monitors}
    records, curves = [], {}
    robots = sorted({p["data"].robot.name for p in prepared})
    for corruption in CORRUPTIONS:
        for robot in [*robots, "all"]:
            pick = [i for i, p in enumerate(prepared) if (robot == "all" or p["data"].robot.name == robot)
                    and corruption in p["variants"] and len(p["rows"])]
            if not pick:
                continue
            groups, clusters = _clusters(*(np.concatenate([getattr(prepared[i]["data"], a)[prepared[i]["rows"]] for i in pick])
                                           for a in ("group", "scene")))
            record = {"corruption": corruption, "robot": robot, "metric": "auroc", "score": "combined",
                      "n_valid": int(len(groups)), "n_corrupt": int(len(groups)), "n_groups": int(len(np.unique(groups))),
                      "clusters": clusters}
            for m in monitors:
                valid = {s: np.concatenate([scores[m][i]["valid"][s] for i in pick]) for s in SCORES}
                corrupt = {s: np.concatenate([scores[m][i][corruption][s] for i in pick]) for s in SCORES}
                result = _auroc_record(valid, corrupt, groups, n_boot, seed)
                if m == "kepler":
                    record.update(result)
                else:
                    record[f"control_{m}"] = result
                curves[(corruption, robot, m)] = (valid["combined"], corrupt["combined"])
            records.append(record)
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULTS).write_text(json.dumps(records, indent=2) + "\n")
    (out / "results.md").write_text(results_table(records))
    for corruption in CORRUPTIONS:
        roc_figure(out / f"roc_{corruption}.png", corruption, {k[1:]: v for k, v in curves.items() if k[0] == corruption})
    return records


def results_table(records: list[dict]) -> str:
    lines = ["| corruption | robot | AUROC (95% CI) | untrained encoder | n valid / corrupt | clusters |", "|---|---|---|---|---|---|"]
    for r in records:
        ctrl = r.get("control_untrained", {}).get("value")
        lines.append(f"| {r['corruption']} | {r['robot']} | {r['value']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}] | "
                     f"{'' if ctrl is None else f'{ctrl:.3f}'} | {r['n_valid']} / {r['n_corrupt']} | {r['n_groups']} {r['clusters']}s |")
    return "\n".join(lines) + "\n"
