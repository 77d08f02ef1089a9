"""The objective comparison (docs/results.md): which training objective gives the best z_v.

Trains one encoder per (role, seed) on the demo corpus with the demo's recipe, then scores them all
with `kepler-probe --experiments objective`, each role beside its own weight-shuffled copy:

| role | kepler-train settings |
|------|-----------------------|
| `kepler` | `--objective paper` (eq. (2) as written) |
| `export` | `--objective export_terms` (the default) |
| `subsets` | `--objective subsets` (I-JEPA-style hidden sets) |
| `vo` | `--variant vision_only --objective paper` (the paper's control, state always masked) |
| `vo_export` | `--variant vision_only --objective export_terms` (the same control under the default objective) |
| `vov` | `--variant vision_only_views` (LeJEPA multi-view crops of the vision stream) |
| `nojsig` | `--objective paper` with `joint_sigreg=False` (the paper's no-joint-SIGReg ablation of `kepler`) |

Every paired row compares two roles that differ in one factor (experiments.OBJECTIVE_PAIRS), checked on
their train_config.json (evaluation.matching) before probing: kepler - vo and export - vo_export differ
only in whether state is seen in training. Under `vision_only` the state streams are masked in every
step, so the state terms of an objective (eq. (2)'s h_m, h_e and export_terms' h_m(z_v), h_e(z_v)) have
no sample to average over and contribute 0: nothing replaces them, and the control's signal is what of
the objective applies to vision alone (h_v from an empty context, SIGReg on u_v, z and, under
export_terms, z_v, with the same batch-standardised v target).

    python examples/objective_comparison.py                      # after `make demo` (its corpus and backbone)
    python examples/objective_comparison.py --seeds 3 --roles kepler export vo vov
    python examples/objective_comparison.py --random-backbone     # the default objective on a random-init ViT
    python examples/objective_comparison.py --roles vo vov --train-only &   # parallel workers, then one probe run
    python examples/objective_comparison.py --dataset DIR --backbone-weights BB --out OUT --roles kepler export vo vo_export \
        --probe-dataset DIR2 --score-on test   # another corpus: train on DIR's train groups, score on DIR2's test groups

The frozen baselines of the same backbone (--baselines, default PT-ViT and its PCA-64) are probed beside
the encoders: each fused role's z_v is paired against them, and every pair is scored on force too where
the corpus has F/T (experiments.Runner.objective).

Writes OUT/runs/<role>/seed<k>/ (kepler-train output folders; a finished one is reused, so the
script resumes), OUT/encoders/<role>/seed<k> (links to their pretrained_model/), and
OUT/probe/results.json + report.md (every role trained so far), whose "Objective comparison" section is
the README table.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from lerobot_kepler.cli_args import ArgumentParser, add_list, positive_int

# role -> (objective name, variant, ObjectiveConfig overrides)
ROLES = {"kepler": ("paper", "fused", {}), "export": ("export_terms", "fused", {}), "subsets": ("subsets", "fused", {}),
         "vo": ("paper", "vision_only", {}), "vo_export": ("export_terms", "vision_only", {}), "vov": ("paper", "vision_only_views", {}),
         "nojsig": ("paper", "fused", {"joint_sigreg": False})}
ABLATION_PAIR = ("kepler", "nojsig", "joint SIGReg")  # kepler-probe --experiments sigreg_ablation
LABELS = {"kepler.z_v": "paper objective", "export.z_v": "export_terms (default)", "subsets.z_v": "subsets",
          "vo.z_v": "vision-only control (paper)", "vo_export.z_v": "vision-only control (export_terms)",
          "vov.z_v": "vision-only multi-view control", "nojsig.z_v": "paper objective without joint SIGReg"}
SHUFFLED_ROLES = ("kepler", "export", "subsets")  # the fused encoders, each paired with its weight-shuffled copy
# The demo's recipe (examples/demo.py): tiny fuser (d=64) on the demo's 64 px patch-8 ViT, batch 64.
EPOCHS, BATCH, BACKBONE = 20, 64, dict(backbone="vit_tiny_patch16_224", backbone_kwargs={"depth": 4, "patch_size": 8}, image_size=64)


def train_role(dataset: Path, out: Path, role: str, seed: int, backbone: dict, cache: Path, epochs: int) -> Path:
    from lerobot_kepler.training import TrainConfig, train
    from lerobot_kepler.training.objective import ObjectiveConfig

    run = out / "runs" / role / f"seed{seed}"
    pretrained = run / "pretrained_model"
    if not (pretrained / "config.json").is_file():
        objective, variant, overrides = ROLES[role]
        tic = time.time()
        train(TrainConfig(datasets=[str(dataset)], out=str(run), cache=str(cache), tiny=True, encoder=backbone, variant=variant,
                          epochs=epochs, batch_size=BATCH, seed=seed, objective=ObjectiveConfig.named(objective, **overrides)))
        print(f"{role} seed {seed}: {time.time() - tic:.0f} s")
    link = out / "encoders" / role / f"seed{seed}"
    link.parent.mkdir(parents=True, exist_ok=True)
    if not link.exists():
        link.symlink_to(pretrained.resolve(), target_is_directory=True)
    return link


def check_pairs(out: Path, roles: list[str]) -> None:
    """Refuse to probe when a paired row's two runs (same seed) differ in more than its named factor."""
    from lerobot_kepler.evaluation.experiments import OBJECTIVE_PAIRS
    from lerobot_kepler.evaluation.matching import describe, matched, train_config

    for a, b, factor in (p for p in (*OBJECTIVE_PAIRS, ABLATION_PAIR) if {p[0], p[1]} <= set(roles)):
        for seed_dir in sorted((out / "encoders" / a).iterdir()):
            other = out / "encoders" / b / seed_dir.name
            if other.exists():
                ok, diffs = matched(train_config(seed_dir), train_config(other), factor)
                if not ok:
                    raise SystemExit(f"{a} vs {b} ({seed_dir.name}): the runs differ in more than {factor!r}: {describe(diffs)}")


def features(out: Path, roles: list[str], shuffled: bool = True, baselines: tuple[str, ...] = ()) -> str:
    """kepler-probe's features (probe()'s one-string form): each role's encoders, their weight-shuffled copies
    (when `shuffled`), then `baselines` (e.g. ("ptvit", "pca64"): frozen features of the first encoder's backbone)."""
    specs = [f"{role}=kepler:{out / 'encoders' / role}" for role in roles]
    if shuffled:
        specs += [f"{role}_shuffled=shuffled:{out / 'encoders' / role}" for role in roles if role in SHUFFLED_ROLES]
    specs += [b.strip() for b in baselines if b.strip()]
    return ",".join(specs)


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m examples.objective_comparison", description=__doc__.split("\n")[0])
    p.add_argument("--dataset", type=Path, default=Path("demo_out/lerobot"), help="converted corpus (make demo writes it)")
    p.add_argument("--backbone-weights", type=Path, default=Path("demo_out/backbone"), help="the demo's pretrained backbone")
    p.add_argument("--random-backbone", action="store_true", help="use the same ViT at random init (no weights) instead")
    p.add_argument("--out", type=Path, default=None, help="output folder (default demo_out/objective, or demo_out/objective_random)")
    add_list(p, "--roles", commas=True, default=list(ROLES), metavar="ROLE", help="roles to train and compare")
    p.add_argument("--seeds", type=positive_int, default=3, help="training seeds per role")
    p.add_argument("--epochs", type=positive_int, default=EPOCHS, help="kepler-train epochs per run")
    p.add_argument("--n-boot", type=positive_int, default=1000, help="cluster-bootstrap replicates")
    p.add_argument("--train-only", action="store_true", help="train the missing runs, skip the probe (parallel workers)")
    p.add_argument("--probe-dataset", type=Path, default=None,
                   help="corpus to probe (default --dataset); its splits.csv must give the training corpus's groups the same split")
    p.add_argument("--score-on", choices=("test", "val"), default="test",
                   help="val while choosing a setting (the test groups are not read), test once for the reported table")
    add_list(p, "--baselines", nargs="*", commas=True, default=["ptvit", "pca64"], metavar="FEATURE",
             help="frozen features probed beside the encoders (none given: none)")
    p.add_argument("--no-shuffled", action="store_true", help="skip the weight-shuffled copies of the fused roles")
    args = p.parse_args(argv)
    roles = args.roles
    if unknown := sorted(set(roles) - set(ROLES)):
        p.error(f"--roles: unknown {unknown}; choose from {sorted(ROLES)}")
    if not (args.dataset / "splits.csv").is_file():
        p.error(f"--dataset {args.dataset}: no splits.csv (run `make demo` first, or give a converted corpus)")
    probe_dataset = args.probe_dataset or args.dataset
    if not (probe_dataset / "splits.csv").is_file():
        p.error(f"--probe-dataset {probe_dataset}: no splits.csv")
    backbone = dict(BACKBONE)
    if not args.random_backbone:
        if not (args.backbone_weights / "model.safetensors").is_file():
            p.error(f"--backbone-weights {args.backbone_weights}: no model.safetensors (run `make demo` first)")
        backbone["backbone_weights"] = str(args.backbone_weights)
    out = args.out or Path("demo_out") / ("objective_random" if args.random_backbone else "objective")
    cache = out / "feature_cache"
    for seed in range(args.seeds):
        for role in roles:
            train_role(args.dataset, out, role, seed, backbone, cache, args.epochs)
    if args.train_only:
        return 0

    from lerobot_kepler.evaluation import probe

    trained = [r for r in ROLES if (out / "encoders" / r).is_dir()]  # every role trained so far, by any worker
    check_pairs(out, trained)
    experiments = ["objective"] + (["sigreg_ablation"] if "nojsig" in trained else [])
    probe([probe_dataset], features(out, trained, not args.no_shuffled, args.baselines), out / "probe",
          experiments=experiments, n_boot=args.n_boot, figures=False, labels=LABELS, score_on=args.score_on)
    print(f"objective comparison: {out / 'probe' / 'report.md'} (+ results.json)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
