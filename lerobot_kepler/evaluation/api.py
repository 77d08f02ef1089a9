"""`probe(datasets, features, out, ...)`: the Python API behind `kepler-probe`.

    from lerobot_kepler.evaluation import probe
    records = probe(["converted/"], "kepler:runs/kev01,ptvit,pca256", "probe_out/")

Loads every dataset (a converted folder or a folder of them), assigns the group-held-out split,
extracts each feature once per dataset (cached under <out>/cache), derives PCA-d, runs the
experiments the given features allow, and writes <out>/results.json, <out>/report.md and figures.
"""

from __future__ import annotations

from pathlib import Path

import torch

from . import report
from lerobot_kepler.data.datasets import find_datasets, load_dataset
from .experiments import Runner
from .extractors import Extractor, by_seed, extract, feature_labels, parse_features
from .extractors.pca import pca_feature, pca_width
from .scoring import SCORE_ON, RobotRows, assemble
from .targets import TargetSpec

def _train_head(loaded, backbone, path: Path, name: str):
    """The "ViT + finetuned linear head" baseline, trained on the train rows of every dataset."""
    from lerobot_kepler.spec import features as kf

    from .extractors.linear_head import LinearHeadFeature, crop_tokens, train_linear_head

    views = torch.cat([crop_tokens(d, backbone, kf.IMAGE if kf.IMAGE in d.video_keys else d.video_keys[0]) for d in loaded])
    return LinearHeadFeature(backbone, train_linear_head(views, path), name)


def _possible_experiments(names: set[str]) -> list[str]:
    can = ["main", "geometry"]
    if "kepler.z" in names:
        can += ["storage", "probe_transfer"]
    if "kepler.z_v" in names:
        can.append("force")
    if any(n.startswith("spec_") for n in names):
        can.append("matrix")
    if any(n.startswith("loro_") for n in names):
        can.append("loro")
    if "matched.z_v" in names:
        can.append("matched")
    if "nojsig.z_v" in names:
        can.append("sigreg_ablation")
    return can


def probe(datasets, features, out, split=None, backbone=None, experiments=None, cache_dir=None,
          n_boot: int = 2000, targets: list[str] | None = None, group_key: str = "episode_index",
          mlp_epochs: int | None = None, batch_size: int = 32, figures: bool = True, labels: dict | None = None,
          score_on: str = "test") -> list[dict]:
    """Run the probe report; returns the records also written to <out>/results.json.

    datasets: paths (dataset folders or folders of them). features: the CLI string
    ("kepler:DIR,ptvit,pca256") or a list of such strings and `Extractor` objects. split: a
    splits.csv (default: the one beside each dataset). backbone: timm name or weights for PT-ViT
    when no Kepler encoder is given. experiments: names from `experiments.EXPERIMENTS` (default:
    every one the features allow). targets: "name=feature[:i,j]" overrides of the probe targets.
    labels: {feature: report label} over the extractors' own labels. score_on: "test" (a reported table)
    or "val" (choosing a knob: the test groups are not read)."""
    if score_on not in SCORE_ON:
        raise ValueError(f"score_on {score_on!r}: use one of {SCORE_ON}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = find_datasets([datasets] if isinstance(datasets, (str, Path)) else datasets)
    loaded = [load_dataset(p, split, group_key) for p in paths]
    extractors, derived = [], []
    for item in [features] if isinstance(features, str) else features:
        if isinstance(item, Extractor):
            extractors.append(item)
        else:
            ex, der = parse_features(item, backbone)
            extractors += ex
            derived += der
    for item in [d for d in derived if d[0] == "linhead-train"]:  # linear heads to train first
        extractors.append(_train_head(loaded, item[2], out / f"{item[1]}.safetensors", item[1]))
    derived = [d for d in derived if d[0] != "linhead-train"]
    if not extractors:
        raise ValueError("no features to probe (pass e.g. 'kepler:DIR,ptvit,pca256')")
    cache = Path(cache_dir) if cache_dir else out / "cache"
    per_dataset = [by_seed(extract(d, extractors, cache, batch_size)) for d in loaded]
    notes = [f"{d.name}: split from {d.split_source}; {int(d.test.sum())} test and {int(d.validation.sum())} validation "
             f"rows of {len(d)}; scored on the {'validation' if score_on == 'val' else 'test'} rows" for d in loaded]
    notes.append(f"cluster bootstrap: {n_boot} replicates over held-out (cfg, task, user) groups "
                 f"(episodes when a robot has fewer than 5 held-out groups; see each record's 'cluster')")
    for name, kind in derived:  # pca<d> features of PT-ViT, fit on the train rows
        projected, note = pca_feature([f["ptvit"][0] for f in per_dataset], [~d.held_out for d in loaded], pca_width(kind))
        for f, p in zip(per_dataset, projected):
            f[name] = [p]
        if note:
            notes.append(f"{name}: {note}")
    specs = [TargetSpec.parse(t) for t in targets] if targets else None
    robots: dict[str, RobotRows] = {}
    for robot in sorted({d.robot_type for d in loaded}):
        rows = assemble(robot, [(d, f) for d, f in zip(loaded, per_dataset) if d.robot_type == robot], specs, score_on)
        if rows.held_out.all() or not rows.held_out.any():  # a split side is empty: nothing to fit or score
            notes.append(f"{robot}: skipped, the split leaves {'no train' if rows.held_out.all() else 'no held-out'} rows")
            continue
        robots[robot] = rows
    if not robots:
        raise ValueError(f"no robot has both train and held-out rows under the split ({'; '.join(notes)})")
    names = set().union(*(set(r.features) for r in robots.values()))
    chosen = list(experiments) if experiments else _possible_experiments(names)
    records = Runner(robots, n_boot=n_boot, mlp_epochs=mlp_epochs).run(chosen)
    report.write(out, records, robots if figures else None, notes, labels={**feature_labels(extractors, derived), **(labels or {})})
    return records
