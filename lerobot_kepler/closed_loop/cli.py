"""`kepler-closed-loop`: policies on the frozen Kepler encoder, trained by lerobot-train and scored by task
success in MetaWorld.

    kepler-closed-loop --task T [--task T2 ...] --demos N --train-steps K --eval-episodes E --out DIR [--device cuda]

Per task: expert demonstrations (converters.metaworld), a LeJEPA backbone (kepler-pretrain-backbone) and a
Kepler encoder (kepler-train) on their train split, z_v as a dataset column (kepler-encode-dataset), the
policies trained by lerobot-train and scored by lerobot-eval on unseen seeds, expert and random rows
beside them. Writes DIR/results.json, results.md, success_rate.png, rollout_strip_<task>.png. Rerun
the same command to resume: finished stages (a DONE.json in their folder) are kept; one made with other
settings is refused, naming the stage and what differs, unless --resume-anyway.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from lerobot_kepler.cli_args import check_device, int_at_least, non_negative_int, positive_int, run_cli
from lerobot_kepler.closed_loop.config import POLICIES, StudyConfig

# Only light modules above: the study (MetaWorld, MuJoCo, LeRobot, torch) is imported once the arguments parse.
PROG = "kepler-closed-loop"
STAGE_FAILED = 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", action="append", required=True, help="MetaWorld MT1 task (repeatable)")
    p.add_argument("--demos", type=int_at_least(2), required=True, help="expert demonstrations per task")
    p.add_argument("--train-steps", type=positive_int, required=True, help="lerobot-train steps per policy")
    p.add_argument("--eval-episodes", type=positive_int, required=True, help="lerobot-eval episodes per task and policy")
    p.add_argument("--out", required=True)
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--size", type=int_at_least(16), default=64, help="camera frame size")
    p.add_argument("--episode-length", type=positive_int, default=200, help="eval steps before an episode fails")
    p.add_argument("--batch-size", type=positive_int, default=16, help="lerobot-train batch size")
    p.add_argument("--eval-batch-size", type=positive_int, default=5, help="envs per lerobot-eval batch")
    p.add_argument("--policies", nargs="+", default=list(POLICIES), help=f"subset of {list(POLICIES)}")
    p.add_argument("--backbone-epochs", type=positive_int, default=10)
    p.add_argument("--encoder-epochs", type=positive_int, default=10)
    p.add_argument("--kepler-train-args", default="", help="extra kepler-train options, e.g. \"--backbone vit_small_patch16_224\"")
    p.add_argument("--eval-seed", type=non_negative_int, default=None, help="first evaluation seed (default 100000)")
    p.add_argument("--tiny", action="store_true", help="tiny networks, 1 backbone/encoder epoch (tests)")
    p.add_argument("--tap-latents", action="store_true", help="record act_z_v's live latent during lerobot-eval")
    p.add_argument("--resume-anyway", action="store_true",
                   help="reuse finished stages even where they were made with other settings (refused by default)")
    p.add_argument("--no-progress", action="store_true")
    return p


def study_config(args: argparse.Namespace) -> StudyConfig:
    """The parsed options as a StudyConfig (ValueError on a bad value, before any work)."""
    extra = {"eval_seed": args.eval_seed} if args.eval_seed is not None else {}
    return StudyConfig(tasks=args.task, demos=args.demos, train_steps=args.train_steps, eval_episodes=args.eval_episodes,
                       out=Path(args.out), device=args.device, size=args.size, episode_length=args.episode_length,
                       batch_size=args.batch_size, eval_batch_size=args.eval_batch_size, policies=args.policies,
                       backbone_epochs=args.backbone_epochs, encoder_epochs=args.encoder_epochs,
                       kepler_train_args=shlex.split(args.kepler_train_args), tiny=args.tiny, tap_latents=args.tap_latents,
                       progress=not args.no_progress, resume_anyway=args.resume_anyway, **extra)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def work() -> int:
        cfg = study_config(args)
        check_device("--device", cfg.device)  # before any stage: every stage runs on it
        from lerobot_kepler.closed_loop.study import StageError, run

        try:
            run(cfg)
        except StageError as err:  # keeps its lines: a failed CLI's log tail
            print(f"{PROG}: error: {err}", file=sys.stderr)
            return STAGE_FAILED
        print((cfg.out / "results.md").read_text())
        return 0

    return run_cli(PROG, work)


if __name__ == "__main__":
    sys.exit(main())
