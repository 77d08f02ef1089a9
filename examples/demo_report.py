"""The probe report of `make demo` (examples/demo.py, step 7): the main table of pixels, PT-ViT
(random-init and self-pretrained), PCA-64, Kepler z_v, its weight-shuffled copy and the vision-only
control, on motor, ee and force, with the paired cluster bootstrap of the self-pretrained backbone
against its random initialisation and of Kepler z_v against every other row (the main experiment's pairs).

Everything runs through `probe` (held-out ridge probes, cluster bootstrap over held-out (cfg, task,
user) groups); this module only adds what the main experiment does not score: force R^2 for every
row of the table and the PT-ViT pair's paired test, both from the scoring module's own functions on
the features `probe` cached. The Kepler encoder and the vision-only control are checked to be matched
arms (evaluation.matching: their train_config.json differ in `variant` only); their rows and the
paired row name the objective both were trained with, and an unmatched pair is labelled so.

`readme_section(records)` renders the README's demo tables from results.json (the README is
regenerated, not typed: tests/examples/test_readme_numbers.py compares the two).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_kepler.data.datasets import find_datasets, load_dataset
from lerobot_kepler.evaluation import report
from lerobot_kepler.evaluation.api import probe
from lerobot_kepler.evaluation.experiments import CONTROL, MAIN_ENCODER, Runner, main_features
from lerobot_kepler.evaluation.extractors import PTViT, RawPixels, by_seed, extract, feature_labels, parse_features, pca_feature, pca_width
from lerobot_kepler.evaluation.matching import describe, matched, train_config
from lerobot_kepler.evaluation.scoring import assemble, mean_over_robots, paired_mean_over_robots, paired_r2_records, r2_records
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

TABLE_TARGETS = ["motor", "ee", "force"]
RANDOM, PRETRAINED = "ptvit_random", "ptvit"
PCA = "pca64"  # a third of the demo ViT-Tiny's 192-d tokens, as the paper's PCA-256 is of ViT-B's 768
SHUFFLED_PAIR = "kepler.z_v - kepler_shuffled.z_v"  # what training added over the same weights without their structure
CONTROL_PAIR = f"{MAIN_ENCODER} - {CONTROL}"  # what state seen in training added, all else matched
PTVIT_FACTOR = "backbone pretraining (LeJEPA on the demo corpus vs the same ViT at random init)"


def _features(encoder_dir, control_dir, random_backbone: KeplerEncoderConfig):
    """(probe's feature list, the same extractors parsed here, derived names); the two lists share
    cache keys, so the second extraction reads probe's cache."""
    own = [RawPixels(), PTViT(FrozenViTBackbone(random_backbone), RANDOM, label="PT-ViT (random-init ViT)")]
    spec = f"kepler:{encoder_dir},kepler_shuffled=shuffled:{encoder_dir},vo:{control_dir},{PRETRAINED},{PCA}"
    parsed, derived = parse_features(spec)
    return [*own, spec], [*own, *parsed], derived


def demo_report(datasets, encoder_dir: str | Path, control_dir: str | Path, random_backbone: KeplerEncoderConfig,
                out: str | Path, pretrained_label: str = "self-pretrained LeJEPA ViT", n_boot: int = 1000) -> dict:
    """Probe the demo's features on the held-out groups of `datasets`; writes <out>/report.md and
    results.json and returns {"table": main table (Markdown), "pair": the PT-ViT paired record,
    "shuffled_pair": Kepler z_v minus its weight-shuffled copy on motor (robot mean), "groups": ...}.

    random_backbone: the config of the untrained ViT of the same architecture as the encoder's
    (self-pretrained) backbone."""
    out = Path(out)
    features, extractors, derived = _features(encoder_dir, control_dir, random_backbone)
    records = probe(datasets, features, out, experiments=["main"], n_boot=n_boot, figures=False)
    loaded = [load_dataset(p) for p in find_datasets([datasets] if isinstance(datasets, (str, Path)) else datasets)]
    per_dataset = [by_seed(extract(d, extractors, out / "cache")) for d in loaded]
    for name, kind in derived:
        for f, p in zip(per_dataset, pca_feature([f[PRETRAINED][0] for f in per_dataset], [~d.held_out for d in loaded], pca_width(kind))[0]):
            f[name] = [p]
    robots = {}
    for robot in sorted({d.robot_type for d in loaded}):
        rows = assemble(robot, [(d, f) for d, f in zip(loaded, per_dataset) if d.robot_type == robot])
        if rows.held_out.any() and rows.train.any():
            robots[robot] = rows
    extra, pair = _force_and_pair(robots, n_boot)
    records += extra
    arms = _arms(encoder_dir, control_dir)
    for r in records:
        if r["feature"] == CONTROL_PAIR:
            r.update(arms["pair"])
        elif r["feature"] == f"{MAIN_ENCODER} - {RANDOM}":
            r["factor"] = "not matched: the trained fuser on the pretrained backbone vs the random-init ViT's pooled tokens"
    labels = feature_labels(extractors, derived) | {PRETRAINED: f"PT-ViT ({pretrained_label})"} | arms["labels"]
    labels |= {name: f"PCA-{pca_width(kind)} of PT-ViT ({pretrained_label})" for name, kind in derived}
    groups = {r: int(len(np.unique(rows.group[rows.held_out]))) for r, rows in robots.items()}
    train_groups = {r: int(len(np.unique(rows.group[rows.train]))) for r, rows in robots.items()}
    notes = [f"held-out (cfg, task, user) groups per robot: {groups}; train groups: {train_groups}",
             f"paired cluster bootstrap: {n_boot} replicates over held-out groups; 1 training seed per encoder",
             f"Kepler encoder vs vision-only control: settings that differ besides `variant`: {arms['pair'].get('unmatched_settings', 'none')}"]
    report.write(out, records, robots, notes=notes, labels=labels)
    shuffled = report.find(records, experiment="main", feature=SHUFFLED_PAIR, target="motor", robot="all", metric="r2_diff")
    control = report.find(records, experiment="main", feature=CONTROL_PAIR, target="motor", robot="all", metric="r2_diff")
    return {"table": report.main_table_markdown(records, labels=labels, targets=TABLE_TARGETS), "pair": pair,
            "shuffled_pair": shuffled, "control_pair": control, "readme": readme_section(records),
            "held_out_groups": groups, "train_groups": train_groups}


def _arms(encoder_dir, control_dir) -> dict:
    """Labels naming the objective each arm was trained with, and the control pair's matching fields
    ({"matched", "unmatched_settings" when not}) from the two runs' train_config.json."""
    a, b = train_config(encoder_dir), train_config(control_dir)
    factor = {"factor": "state in training"}
    if a is None or b is None:
        return {"labels": {}, "pair": {**factor, "matched": False, "unmatched_settings": "no train_config.json to compare"}}
    ok, other = matched(a, b, "state in training")
    name_a, name_b = a["objective"]["name"], b["objective"]["name"]
    return {"labels": {MAIN_ENCODER: f"Kepler z_v ({name_a} objective)", CONTROL: f"vision-only control z_v^vo ({name_b} objective)"},
            "pair": {**factor, "matched": ok, **({} if ok else {"unmatched_settings": describe(other)})}}


def readme_section(records: list[dict]) -> str:
    """The README's demo tables from one run's results.json records: the main table (robot mean,
    motor / ee / force) and the paired robot-mean differences with the factor each pair varies."""
    labels = report.labels_of(records)
    return (report.main_table_markdown(records, labels=labels, targets=TABLE_TARGETS)
            + "\nPaired cluster bootstrap on the robot mean (a minus b; held-out groups resampled, independently per robot):\n\n"
            + report.paired_table_markdown([r for r in records if r.get("experiment") == "main"], labels))


def _force_and_pair(robots: dict, n_boot: int) -> tuple[list[dict], dict | None]:
    """Force R^2 of every main feature (per robot and the robot mean), and the paired test of
    PT-ViT (self-pretrained) minus PT-ViT (random-init) on motor, per robot and on the robot mean."""
    runner = Runner(robots, n_boot=n_boot)
    out, reps = [], {}
    for name, rows in robots.items():
        if "force" not in rows.targets:
            continue
        for feature in main_features(rows.features):
            rec, r, _ = r2_records(rows, feature, "force", n_boot=n_boot)
            reps[(feature, "force", "ridge", None, name)] = r
            out.append({**rec, "experiment": "main"})
    out += [{**r, "experiment": "main"} for r in mean_over_robots(out, runner.mean_robots, reps)]
    pairs, diff_reps = [], {}
    for name, rows in robots.items():
        rec, reps_ab = paired_r2_records(rows, PRETRAINED, RANDOM, "motor", n_boot)
        pairs.append({**rec, "experiment": "main", "factor": PTVIT_FACTOR})
        diff_reps[(rec["feature"], "motor", name)] = reps_ab
    means = [{**r, "experiment": "main", "factor": PTVIT_FACTOR} for r in paired_mean_over_robots(pairs, diff_reps, runner.mean_robots)]
    out += pairs + means
    pair = means[0] if means else None
    return out, pair
