"""`kepler-train`: train a Kepler encoder on converted datasets; OUT/pretrained_model/ gets the encoder
(model.safetensors, config.json, the predictor heads), OUT/train_log.jsonl its per-step losses.

    kepler-train --dataset out/rh20t --out runs/kev01                       # the paper's settings
    kepler-train --dataset out/rh20t/rh20t_cfg3 --out runs/ur5 --robots ur5  # a specialist
    kepler-train --dataset DATA --out runs/vo --variant vision_only         # the vision-only control
    kepler-train --dataset DATA --out runs/vov --variant vision_only_views  # the multi-view vision-only control
    kepler-train --dataset DATA --out runs/x --objective export_terms       # a named objective
    kepler-train --dataset DATA --out runs/small --tiny --epochs 3 --batch-size 64
    kepler-train --dataset pusht --out runs/pt --scene-feature observation.environment_state   # keypoints as the scene

--backbone takes a timm name (no weights: a randomly initialised backbone seeded by
--backbone-seed, logged as such), or weights: a local .safetensors file, a folder holding
model.safetensors, or a hub repo id ("org/name"), whose timm architecture is --backbone-arch
(default vit_base_patch16_224). --backbone-weights gives weights for a timm-name --backbone.
Multi-process: `accelerate launch --num_processes N -m lerobot_kepler.training.cli ...`.
"""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING

from lerobot_kepler.cli_args import (ArgumentParser, add_backbone_args, add_backbone_precision, add_list, add_precision,
                                     backbone_fields, non_negative_int, positive_float, positive_int, run_cli)

if TYPE_CHECKING:
    from lerobot_kepler.training.trainer import TrainConfig

# Only light modules above: the trainer (torch, timm, LeRobot) is imported once the arguments parse.
PROG = "kepler-train"
logger = logging.getLogger(PROG)


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__)
    add_list(p, "--dataset", required=True, metavar="PATH", help="converted dataset folder(s) or folder(s) of them")
    p.add_argument("--out", required=True, help="output folder; the encoder lands in OUT/pretrained_model/")
    p.add_argument("--cache", help="feature cache folder (default OUT/feature_cache)")
    p.add_argument("--epochs", type=positive_int, default=40, help="passes over the train rows")
    p.add_argument("--batch-size", type=positive_int, default=256, help="global batch size")
    p.add_argument("--lr", type=positive_float, default=1e-3, help="peak AdamW learning rate")
    p.add_argument("--weight-decay", type=float, default=1e-4, help="AdamW weight decay")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the initialisation, the batch order and the sampled rows")
    p.add_argument("--variant", default="fused", help="fused, or a control: vision_only (z_v alone), vision_only_views (z_v of every camera)")
    add_list(p, "--robots", metavar="ROBOT", help="specialist: train on these robot types only (e.g. ur5)")
    p.add_argument("--budget-frames", type=positive_int, help="data-budget control: random subset of N train rows")
    add_list(p, "--budget-like", metavar="ROBOT", help="data-budget control sized like these robots' train rows")
    add_backbone_args(p)
    p.add_argument("--backbone-seed", type=int, help="seed of a randomly initialised backbone")
    p.add_argument("--image-size", type=positive_int, help="frame size the backbone sees (default 224; the demo's backbone: 64)")
    p.add_argument("--tiny", action="store_true", help="start from KeplerEncoderConfig.tiny() (small random ViT, d=64)")
    p.add_argument("--dim", type=positive_int, help="latent width d (paper: 256)")
    p.add_argument("--queries", type=positive_int, help="learned queries M (paper: 8)")
    p.add_argument("--depth", type=positive_int, help="cross-attention blocks L (paper: 2)")
    p.add_argument("--heads", type=positive_int, help="attention heads (paper: 8)")
    p.add_argument("--scene-feature", default="auto", metavar="COLUMN",
                   help="the column read as the scene modality (hidden in z_v, predicted by the objective): auto (default) = "
                        "observation.scene_state where a dataset has it, else none; none = no scene; or a column name, e.g. "
                        "observation.environment_state for a dataset whose environment state is the scene")
    p.add_argument("--no-joint-sigreg", action="store_true",
                   help="the paper's no-joint-SIGReg ablation: leave SIGReg(z) out of the loss (still logged)")
    p.add_argument("--objective", default=None,
                   help="named objective: paper (eq. (2) as written), export_terms, subsets; checked once the arguments "
                        "parse (default: the trainer's own)")
    p.add_argument("--target", choices=("encoder", "projection"), default=None,
                   help="EMA target: eq. (2)'s EMA encoder with only k visible, or the figure caption's EMA projection "
                        "(default: the named objective's)")
    add_precision(p, "training step precision (fp32 under auto for --tiny, where bf16 is slower)")
    add_backbone_precision(p)
    p.add_argument("--checkpoint-every", type=positive_int, help="steps between checkpoints (always at each epoch end)")
    p.add_argument("--no-resume", action="store_true", help="start over: ignore (and replace) an existing OUT/checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace a finished OUT/pretrained_model of another run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def parse_args(argv=None) -> TrainConfig:
    p = build_parser()
    a = p.parse_args(argv)  # a typo stops here, before the imports below
    from lerobot_kepler.training.objective import DEFAULT_OBJECTIVE, OBJECTIVES, ObjectiveConfig
    from lerobot_kepler.training.trainer import VARIANTS, TrainConfig

    for flag, value, names in (("--variant", a.variant, VARIANTS), ("--objective", a.objective, sorted(OBJECTIVES))):
        if value is not None and value not in names:
            p.error(f"argument {flag}: invalid choice: {value!r} (choose from {', '.join(names)})")
    a.objective = a.objective or DEFAULT_OBJECTIVE
    encoder = backbone_fields(a.backbone, a.backbone_arch, a.backbone_weights)
    for name, value in (("backbone_kwargs", a.backbone_kwargs), ("backbone_precision", a.backbone_precision), ("backbone_seed", a.backbone_seed), ("image_size", a.image_size), ("dim", a.dim),
                        ("num_queries", a.queries), ("depth", a.depth), ("heads", a.heads)):
        if value is not None:
            encoder[name] = value
    objective = {**({"target": a.target} if a.target else {}), **({"joint_sigreg": False} if a.no_joint_sigreg else {})}
    return TrainConfig(
        datasets=a.dataset, out=a.out, cache=a.cache, epochs=a.epochs, batch_size=a.batch_size, lr=a.lr,
        weight_decay=a.weight_decay, seed=a.seed, variant=a.variant, robots=a.robots, budget_frames=a.budget_frames,
        budget_like_robots=a.budget_like, encoder=encoder, tiny=a.tiny, scene_feature=a.scene_feature, objective=ObjectiveConfig.named(a.objective, **objective),
        precision=a.precision, checkpoint_every=a.checkpoint_every, resume=not a.no_resume, progress=not a.no_progress, overwrite=a.overwrite,
    )


def validate(cfg) -> None:
    """What is checkable before any work (train() then checks OUT): datasets, robot names, the encoder config,
    local weights, and outputs outside the input datasets."""
    from lerobot_kepler.data.datasets import find_datasets
    from lerobot_kepler.data.outputs import refuse_inside
    from lerobot_kepler.model.hub import local_or_hub
    from lerobot_kepler.spec.robots import get_robot

    find_datasets(cfg.datasets)
    refuse_inside(cfg.out, "--out", {"--dataset": cfg.datasets})
    if cfg.cache:
        refuse_inside(cfg.cache, "--cache", {"--dataset": cfg.datasets})
    for robot in [*(cfg.robots or ()), *(cfg.budget_like_robots or ())]:
        get_robot(robot)
    encoder = cfg.encoder_config()
    if encoder.backbone_weights:
        local_or_hub(encoder.backbone_weights, "backbone weights file or folder")


def main(argv=None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", force=True)
    out = []

    def work() -> None:
        cfg = parse_args(argv)
        validate(cfg)
        out.append(cfg.out)
        from lerobot_kepler.data.outputs import main_writer_lock
        from lerobot_kepler.training.trainer import train

        with main_writer_lock(cfg.out, PROG):  # one writer per run folder; readers (probes) stay allowed
            logger.info("encoder written to %s", train(cfg))

    def resume() -> str:
        from lerobot_kepler.engine.checkpoint import resume_point

        return resume_point(out[0]) if out else ""

    return run_cli(PROG, work, resume)


if __name__ == "__main__":
    raise SystemExit(main())
