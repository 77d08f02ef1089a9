"""`kepler-probe`: probe frozen features of LeRobot datasets and write report.md + results.json.

    kepler-probe --dataset converted/ --features kepler:runs/kev01,ptvit,pca256 --out probe_out/
    # a kepler:DIR feature brings its controls (shuffled:DIR, pixels) unless --no-controls
    kepler-probe --dataset converted/ --features kepler:runs/kev01,vo:runs/vo,spec_ur5=kepler:runs/ur5,ptvit,pca256 \\
        --experiments main,matrix --out probe_out/

See `lerobot_kepler.evaluation.extractors` (feature options) and `.experiments` (experiments and the
feature names each one reads).
"""

from __future__ import annotations

import argparse

from lerobot_kepler.cli_args import add_backbone_args, positive_int, run_cli

# Only light modules above: the probe stack (torch, timm, sklearn, LeRobot) is imported after parsing.
PROG = "kepler-probe"


def experiment_names(text: str) -> list[str]:
    """argparse type: comma-separated names (checked against `EXPERIMENTS` once the arguments parse)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"names no experiment, got {text!r}")
    return names


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", nargs="+", required=True, help="converted dataset folder(s) or folder(s) of them")
    p.add_argument("--features", required=True, help="comma-separated: kepler:DIR, vo:DIR, shuffled:DIR, pixels, ptvit, pca<d> (d below the backbone width: pca256 on ViT-B), linhead:FILE, NAME=...")
    p.add_argument("--out", required=True, help="output folder (results.json, report.md, figures, cache/)")
    p.add_argument("--split", default=None, help="splits.csv (default: the one in each dataset folder's parent)")
    p.add_argument("--score-on", choices=["test", "val"], default="test",
                   help="held-out side to score: test (a reported table, default) or val (choosing a knob; the test groups are not read)")
    add_backbone_args(p, ("--backbone",), backbone_help="timm name or ViT-B/16 weights for PT-ViT when no Kepler encoder is given")
    p.add_argument("--experiments", type=experiment_names, default=None, help="comma-separated subset of experiments.EXPERIMENTS (default: all the features allow)")
    p.add_argument("--target", action="append", default=None, help="custom target NAME=FEATURE[:i,j,...] (repeatable)")
    p.add_argument("--group-key", default="episode_index", help="split group column for datasets without splits.csv")
    p.add_argument("--n-boot", type=positive_int, default=2000, help="cluster-bootstrap replicates")
    p.add_argument("--mlp-epochs", type=positive_int, default=None, help="MLP probe epochs (default 300)")
    p.add_argument("--batch-size", type=positive_int, default=32)
    p.add_argument("--cache-dir", default=None, help="feature cache (default: OUT/cache)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--no-controls", action="store_true",
                   help="do not add the controls a kepler:DIR feature is read against (its shuffled:DIR copy, pixels)")
    return p


def check_args(parser: argparse.ArgumentParser, args) -> None:
    """Before any dataset or encoder loads: experiment names, duplicate feature names, --out outside the inputs."""
    from lerobot_kepler.data.datasets import find_datasets
    from lerobot_kepler.data.outputs import refuse_inside

    from .experiments import EXPERIMENTS
    from .extractors import feature_entries

    unknown = [n for n in args.experiments or () if n not in EXPERIMENTS]
    if unknown:
        parser.error(f"argument --experiments: unknown experiment(s) {unknown}; choose from {','.join(EXPERIMENTS)}")
    feature_entries(args.features)
    find_datasets(args.dataset)
    refuse_inside(args.out, "--out", {"--dataset": args.dataset})
    if args.cache_dir:
        refuse_inside(args.cache_dir, "--cache-dir", {"--dataset": args.dataset})


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)

    def work() -> None:
        check_args(parser, args)
        from .api import probe
        from .extractors import with_controls

        if not args.no_controls and (features := with_controls(args.features)) != args.features:
            print(f"{PROG}: controls added: {features[len(args.features) + 1:]} (--no-controls to leave them out)")
            args.features = features

        records = probe(args.dataset, args.features, args.out, split=args.split, backbone=args.backbone,
                        experiments=args.experiments,
                        cache_dir=args.cache_dir, n_boot=args.n_boot, targets=args.target, group_key=args.group_key,
                        mlp_epochs=args.mlp_epochs, batch_size=args.batch_size, figures=not args.no_figures,
                        score_on=args.score_on)
        print(f"{PROG}: {len(records)} records -> {args.out}/results.json, {args.out}/report.md")

    return run_cli(PROG, work)


if __name__ == "__main__":
    raise SystemExit(main())
