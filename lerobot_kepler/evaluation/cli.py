"""`kepler-probe`: probe frozen features of LeRobot datasets and write report.md + results.json.

    kepler-probe --dataset converted/ --features kepler:runs/kev01 ptvit pca256 --out probe_out/
    # a kepler:DIR feature brings its controls (shuffled:DIR, pixels) unless --no-controls
    kepler-probe --dataset converted/ --features kepler:runs/kev01 vo:runs/vo spec_ur5=kepler:runs/ur5 ptvit pca256 \\
        --experiments main matrix --out probe_out/

Features: kepler:DIR (an encoder's latents), vo:DIR (a vision-only control), shuffled:DIR (its weight-shuffled
copy), pixels[:SIZE], ptvit (the frozen backbone's mean token), pca<d>, linhead[:FILE], each optionally NAME=...
"""

from __future__ import annotations

import argparse

from lerobot_kepler.cli_args import ArgumentParser, add_backbone_args, add_list, positive_int, run_cli

# Only light modules above: the probe stack (torch, timm, sklearn, LeRobot) is imported after parsing.
PROG = "kepler-probe"


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__)
    add_list(p, "--dataset", required=True, metavar="PATH", help="converted dataset folder(s) or folder(s) of them")
    add_list(p, "--features", required=True, commas=True, metavar="FEATURE",
             help="features to probe (above): kepler:DIR vo:DIR shuffled:DIR pixels ptvit pca<d> (d below the backbone "
                  "width: pca256 on ViT-B) linhead:FILE NAME=...")
    p.add_argument("--out", required=True, help="output folder (results.json, report.md, figures, cache/)")
    p.add_argument("--split", default=None, help="splits.csv (default: the one in each dataset folder's parent)")
    p.add_argument("--score-on", choices=["test", "val"], default="test",
                   help="held-out side to score: test (a reported table, default) or val (choosing a knob; the test groups are not read)")
    add_backbone_args(p, ("--backbone",), backbone_help="timm name or ViT-B/16 weights for PT-ViT when no Kepler encoder is given")
    add_list(p, "--experiments", commas=True, metavar="NAME",
             help="experiments to run, checked once the arguments parse (default: all the features allow)")
    add_list(p, "--probe-target", metavar="NAME=FEATURE[:i,j]",
             help="custom probe targets NAME=FEATURE[:i,j,...]: a feature's columns as the target")
    p.deprecate("--target", "--probe-target")
    p.add_argument("--group-key", default="episode_index", help="split group column for datasets without splits.csv")
    p.add_argument("--n-boot", type=positive_int, default=2000, help="cluster-bootstrap replicates")
    p.add_argument("--mlp-epochs", type=positive_int, default=None, help="MLP probe epochs (default 300)")
    p.add_argument("--batch-size", type=positive_int, default=32, help="frames per backbone forward")
    p.add_argument("--cache", default=None, help="feature cache folder (default OUT/cache)")
    p.deprecate("--cache-dir", "--cache")
    p.add_argument("--no-figures", action="store_true", help="write no figures")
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
        parser.error(f"argument --experiments: unknown experiment(s) {unknown}; choose from {' '.join(EXPERIMENTS)}")
    feature_entries(args.features)
    find_datasets(args.dataset)
    refuse_inside(args.out, "--out", {"--dataset": args.dataset})
    if args.cache:
        refuse_inside(args.cache, "--cache", {"--dataset": args.dataset})


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.features = ",".join(args.features)  # the probe's one-string form of the feature list

    def work() -> None:
        check_args(parser, args)
        from .api import probe
        from .extractors import with_controls

        if not args.no_controls and (features := with_controls(args.features)) != args.features:
            print(f"{PROG}: controls added: {features[len(args.features) + 1:]} (--no-controls to leave them out)")
            args.features = features

        records = probe(args.dataset, args.features, args.out, split=args.split, backbone=args.backbone,
                        experiments=args.experiments,
                        cache_dir=args.cache, n_boot=args.n_boot, targets=args.probe_target, group_key=args.group_key,
                        mlp_epochs=args.mlp_epochs, batch_size=args.batch_size, figures=not args.no_figures,
                        score_on=args.score_on)
        print(f"{PROG}: {len(records)} records -> {args.out}/results.json, {args.out}/report.md")

    return run_cli(PROG, work)


if __name__ == "__main__":
    raise SystemExit(main())
