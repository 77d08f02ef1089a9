"""Why training can leave z_v below its own weight-shuffled copy: a measured sweep.

On rendered scenes (the closed-loop study's MetaWorld demonstrations) the default `kepler-train` run
gives a z_v whose held-out motor R² is below that of the same fuser with its weights shuffled, and raw
pixels beat both. Each cell here changes one knob of the default recipe (export_terms objective, the
demo's tiny fuser, batch 64) and is probed with `kepler-probe` beside its own shuffled copy and the
raw-pixel floor on the same held-out episodes (paired cluster bootstrap):

| cell | what changes from `base` |
|---|---|
| `base` | nothing: 10 epochs, d=64, SIGReg weight 0.05 (the study's encoder recipe) |
| `epochs40` | 40 epochs |
| `epochs80` | 80 epochs |
| `sigreg25` | 40 epochs, SIGReg weight 0.25 (prediction 0.75) |
| `raw_targets` | 40 epochs, targets not batch-standardised (target_norm none) |
| `d256` | 40 epochs, d=256 (the paper's width) |

    python examples/shuffled_gap.py --dataset study/reach-v3/demos/reach-v3 [--dataset ...] \
        --backbone-weights study/reach-v3/backbone --out shuffled_gap/     # or --random-backbone

All cells share one feature cache (one backbone pass). Writes OUT/runs/<cell>/ (kepler-train output,
reused when finished, so the script resumes), OUT/probe/<cell>/ (kepler-probe output) and
OUT/results.json + results.md (one row per cell: z_v, shuffled, pixels, the paired differences).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lerobot_kepler.cli_args import ArgumentParser, add_list, non_negative_int, positive_int

# The study's encoder recipe (lerobot_kepler/closed_loop/stages.encoder): the 64 px patch-8 4-block ViT.
BACKBONE = dict(backbone="vit_tiny_patch16_224", backbone_kwargs={"depth": 4, "patch_size": 8}, image_size=64)
BATCH = 64
# cell -> (epochs, encoder overrides, ObjectiveConfig overrides of export_terms); every cell but `base`
# differs from REFERENCE[cell] in its named knob only (tests/examples/test_shuffled_gap.py checks it).
CELLS = {
    "base": (10, {}, {}),
    "epochs40": (40, {}, {}),
    "epochs80": (80, {}, {}),
    "sigreg25": (40, {}, {"sigreg_weight": 0.25, "pred_weight": 0.75}),
    "raw_targets": (40, {}, {"target_norm": "none"}),
    "d256": (40, {"dim": 256}, {}),
}
REFERENCE = {"epochs40": "base", "epochs80": "epochs40", "sigreg25": "epochs40", "raw_targets": "epochs40", "d256": "epochs40"}
PAIRS = (("kepler.z_v - shuffled.z_v", "z_v - shuffled"), ("kepler.z_v - pixels", "z_v - pixels"))


def cell_config(datasets: list[str], out: Path, cell: str, backbone: dict, seed: int):
    """The TrainConfig of `cell`: the study's encoder recipe with the cell's changes."""
    from lerobot_kepler.training import TrainConfig
    from lerobot_kepler.training.objective import DEFAULT_OBJECTIVE, ObjectiveConfig

    epochs, encoder, objective = CELLS[cell]
    return TrainConfig(datasets=datasets, out=str(out / "runs" / cell), cache=str(out / "feature_cache"), tiny=True,
                       encoder={**backbone, **encoder}, epochs=epochs, batch_size=BATCH, seed=seed, progress=False,
                       objective=ObjectiveConfig.named(DEFAULT_OBJECTIVE, **objective))


def train_cell(datasets: list[str], out: Path, cell: str, backbone: dict, seed: int) -> Path:
    from lerobot_kepler.training import train

    cfg = cell_config(datasets, out, cell, backbone, seed)
    pretrained = Path(cfg.out) / "pretrained_model"
    if not (pretrained / "config.json").is_file():
        train(cfg)
    return pretrained


def probe_cell(datasets: list[str], out: Path, cell: str, encoder: Path, n_boot: int) -> dict:
    """z_v, its shuffled copy and pixels on motor (all robots), with the paired differences."""
    from lerobot_kepler.evaluation import probe

    folder = out / "probe" / cell
    if not (folder / "results.json").is_file():
        probe(datasets, f"kepler:{encoder},shuffled:{encoder},pixels", folder, experiments=["main"], n_boot=n_boot,
              figures=False, cache_dir=out / "probe_cache" / cell)
    records = [r for r in json.loads((folder / "results.json").read_text()) if r["target"] == "motor" and r["robot"] == "all"]
    by_feature = {r["feature"]: r for r in records}
    row = {"cell": cell, **{name: round(by_feature[f]["value"], 3) for f, name in
                            (("kepler.z_v", "z_v"), ("shuffled.z_v", "shuffled"), ("pixels", "pixels"))}}
    for feature, name in PAIRS:
        r = by_feature[feature]
        row[name] = [round(r["value"], 3), round(r["ci_low"], 3), round(r["ci_high"], 3)]
    log = [json.loads(line) for line in (encoder.parent / "train_log.jsonl").read_text().splitlines() if line.strip()]
    last = next(entry for entry in reversed(log) if "rankme_z_v_heldout" in entry)
    row["rankme_z_v"], row["rankme_backbone"] = round(last["rankme_z_v_heldout"], 1), round(last["rankme_backbone_heldout"], 1)
    return row


def table(rows: list[dict]) -> str:
    def ci(v):
        return f"{v[0]:+.3f} [{v[1]:+.3f}, {v[2]:+.3f}]"
    lines = ["| cell | z_v motor R² | shuffled | pixels | z_v − shuffled | z_v − pixels | RankMe z_v (backbone) |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['cell']} | {r['z_v']:.3f} | {r['shuffled']:.3f} | {r['pixels']:.3f} | {ci(r['z_v - shuffled'])} | "
              f"{ci(r['z_v - pixels'])} | {r['rankme_z_v']} ({r['rankme_backbone']}) |" for r in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m examples.shuffled_gap", description=__doc__.split("\n")[0])
    add_list(p, "--dataset", required=True, metavar="PATH", help="LeRobot dataset folder(s)")
    p.add_argument("--backbone-weights", type=Path, default=None, help="a kepler-pretrain-backbone folder")
    p.add_argument("--random-backbone", action="store_true", help="the same ViT at random init")
    p.add_argument("--out", type=Path, required=True, help="output folder (results.json, results.md, one folder per cell)")
    add_list(p, "--cells", commas=True, default=list(CELLS), metavar="CELL", help="cells of the sweep to run")
    p.add_argument("--seed", type=non_negative_int, default=0, help="training seed of every cell")
    p.add_argument("--n-boot", type=positive_int, default=1000, help="cluster-bootstrap replicates")
    args = p.parse_args(argv)
    cells = args.cells
    if unknown := sorted(set(cells) - set(CELLS)):
        p.error(f"--cells: unknown {unknown}; choose from {list(CELLS)}")
    if args.random_backbone == (args.backbone_weights is not None):
        p.error("give exactly one of --backbone-weights DIR and --random-backbone")
    for d in args.dataset:
        if not (Path(d) / "meta" / "info.json").is_file():
            p.error(f"--dataset {d}: not a LeRobot dataset (no meta/info.json)")
    backbone = dict(BACKBONE)
    if args.backbone_weights is not None:
        if not (args.backbone_weights / "model.safetensors").is_file():
            p.error(f"--backbone-weights {args.backbone_weights}: no model.safetensors")
        backbone["backbone_weights"] = str(args.backbone_weights)
    rows = []
    for cell in cells:
        encoder = train_cell(args.dataset, args.out, cell, backbone, args.seed)
        rows.append(probe_cell(args.dataset, args.out, cell, encoder, args.n_boot))
        result = {"datasets": args.dataset, "backbone": backbone, "seed": args.seed, "cells": {c: list(CELLS[c]) for c in cells},
                  "rows": rows}
        (args.out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
        (args.out / "results.md").write_text(table(rows))
        print(table(rows), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
