"""Invalid-state monitor API: `calibrate`, `score_dataset`, `evaluate` (the `kepler-monitor` commands).

- calibrate: score the held-out rows of valid data (never train rows: the encoder was fit on them)
  and keep, per robot and score, the distribution summary and the threshold at a chosen false-alarm
  rate (the (1 - rate) quantile of valid scores).
- score_dataset: per-row scores of a dataset (all rows or some episodes), flagged against a calibration.
- evaluate: corrupt held-out frames (monitor.corrupt), AUROC per corruption and robot with a
  cluster-bootstrap interval over held-out groups, of the paper's eq. (2) score (`eq2`, the headline)
  and beside it of this package's `combined` score (eq. (2) plus the *_from_v terms), each against the
  same monitor built on the untrained encoder, with the paired bootstrap of trained minus untrained
  (both monitors scored on the same resamples); writes results.json, results.md, roc_<corruption>.png
  (eq2) and roc_<corruption>_combined.png.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from lerobot_kepler.data.datasets import ProbeDataset, find_datasets, load_dataset
from lerobot_kepler.bootstrap import paired_test, statistic_replicates, summarise
from lerobot_kepler.monitor.corrupt import observed_ranges, out_of_range, scene_swap
from lerobot_kepler.monitor.state_columns import state_columns
from lerobot_kepler.monitor.figures import roc_figure
from lerobot_kepler.monitor.score_rows import score_rows
from lerobot_kepler.monitor.surprise import AGGREGATES, COMBINED, HEADLINE, SCORES, SurpriseMonitor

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


NO_INTERVAL = {"se": float("nan"), "ci_low": float("nan"), "ci_high": float("nan")}


def _auroc(valid: dict, corrupt: dict, score: str, groups: np.ndarray, n_boot: int, seed: int, stream: str) -> tuple[dict, np.ndarray]:
    """AUROC of one score, corrupted (1) against valid (0) copies of the same frames, with its
    cluster-bootstrap interval; returns (result, replicates [B] (NaN without two clusters)).
    `stream` (the robot) fixes the resamples, so every score and monitor of one record shares them."""
    labels = np.r_[np.zeros(len(groups)), np.ones(len(groups))]
    values = np.r_[valid[score], corrupt[score]]
    point = float(roc_auc_score(labels, values))
    if len(np.unique(groups)) < 2:
        return {"value": point, **NO_INTERVAL}, np.full(n_boot, np.nan)
    reps = statistic_replicates(np.r_[groups, groups], lambda idx: roc_auc_score(labels[idx], values[idx]), n_boot, seed, stream=stream)
    return {"value": point, **summarise(point, reps)}, reps


def _by_score(valid: dict, corrupt: dict) -> dict:
    """Pooled AUROC of each per-term score on the frames that have it (no ee scores without a F/T sensor)."""
    out = {}
    for k in (s for s in SCORES if s not in AGGREGATES):
        labels = np.r_[np.zeros(len(valid[k])), np.ones(len(corrupt[k]))]
        values = np.r_[valid[k], corrupt[k]]
        has = np.isfinite(values)
        if len(np.unique(labels[has])) == 2:
            out[k] = float(roc_auc_score(labels[has], values[has]))
    return out


def _auroc_record(by_monitor: dict[str, tuple[dict, dict]], groups: np.ndarray, n_boot: int, seed: int, stream: str) -> dict:
    """by_monitor: monitor name -> (valid scores, corrupted scores). The trained monitor ("kepler")
    gives the record's headline `value` (eq. (2)) and `combined`; each control gives `control_<name>`
    with the same two, and `vs_<name>` the paired bootstrap of trained minus control per score."""
    results, reps = {}, {}
    for m, (valid, corrupt) in by_monitor.items():
        for score in AGGREGATES:
            results[m, score], reps[m, score] = _auroc(valid, corrupt, score, groups, n_boot, seed, stream)
    record = {**results["kepler", HEADLINE], COMBINED: results["kepler", COMBINED], "by_score": _by_score(*by_monitor["kepler"])}
    for m in (m for m in by_monitor if m != "kepler"):
        record[f"control_{m}"] = {**results[m, HEADLINE], COMBINED: results[m, COMBINED], "by_score": _by_score(*by_monitor[m])}
        record[f"vs_{m}"] = {score: paired_test(results["kepler", score]["value"] - results[m, score]["value"],
                                                reps["kepler", score] - reps[m, score]) for score in AGGREGATES}
    return record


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
            record = {"corruption": corruption, "robot": robot, "metric": "auroc", "score": HEADLINE,
                      "n_valid": int(len(groups)), "n_corrupt": int(len(groups)), "n_groups": int(len(np.unique(groups))),
                      "clusters": clusters}
            by_monitor = {}
            for m in monitors:
                by_monitor[m] = tuple({s: np.concatenate([scores[m][i][variant][s] for i in pick]) for s in SCORES}
                                      for variant in ("valid", corruption))
                for score in AGGREGATES:
                    curves[(corruption, score, robot, m)] = (by_monitor[m][0][score], by_monitor[m][1][score])
            record.update(_auroc_record(by_monitor, groups, n_boot, seed, stream=robot))
            records.append(record)
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULTS).write_text(json.dumps(records, indent=2) + "\n")
    (out / "results.md").write_text(results_table(records))
    for corruption in CORRUPTIONS:
        for score in AGGREGATES:
            name = f"roc_{corruption}.png" if score == HEADLINE else f"roc_{corruption}_{score}.png"
            roc_figure(out / name, corruption, {k[2:]: v for k, v in curves.items() if k[:2] == (corruption, score)}, score)
    return records


def _auroc_cell(result: dict) -> str:
    text = f"{result['value']:.3f}"
    return text + (f" [{result['ci_low']:.3f}, {result['ci_high']:.3f}]" if np.isfinite(result["ci_low"]) else "")


def _diff_cell(test: dict | None) -> str:
    if test is None:
        return ""
    return f"{test['diff']:+.3f}" + (f" [{test['ci_low']:+.3f}, {test['ci_high']:+.3f}]" if np.isfinite(test["ci_low"]) else "")


def results_table(records: list[dict]) -> str:
    """The headline (eq. (2)) AUROC and `combined` beside it, each with the untrained encoder's and the
    paired trained-minus-untrained difference."""
    lines = ["| corruption | robot | eq. (2) AUROC (95% CI) | untrained | trained − untrained | combined AUROC (95% CI) | untrained "
             "| trained − untrained | n valid / corrupt | clusters |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        ctrl, vs = r.get("control_untrained"), r.get("vs_untrained", {})
        control = ["" if ctrl is None else f"{ctrl[s]['value'] if s == COMBINED else ctrl['value']:.3f}" for s in AGGREGATES]
        lines.append(f"| {r['corruption']} | {r['robot']} | {_auroc_cell(r)} | {control[0]} | {_diff_cell(vs.get(HEADLINE))} | "
                     f"{_auroc_cell(r[COMBINED])} | {control[1]} | {_diff_cell(vs.get(COMBINED))} | "
                     f"{r['n_valid']} / {r['n_corrupt']} | {r['n_groups']} {r['clusters']}s |")
    return "\n".join(lines) + "\n"
