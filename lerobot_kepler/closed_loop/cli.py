"""`kepler-closed-loop`: policies on the frozen Kepler encoder, trained by lerobot-train and scored by task
success in MetaWorld.

    kepler-closed-loop --task T [T2 ...] --demos N [N2 ...] --train-steps K --eval-episodes E --out DIR
        [--train-seeds 3] [--recipes recipes.json] [--wall-clock-budget S] [--device cuda]
    kepler-closed-loop --search --task T ... --demos N --eval-episodes E --out DIR [--search-lr ...] [--search-steps ...]
    kepler-closed-loop --expert-check --task T ... --eval-episodes 20 --episode-length 500 --out DIR

Per task: expert demonstrations (converters.metaworld), a LeJEPA backbone (kepler-pretrain-backbone) and a
Kepler encoder (kepler-train) on their train split, z_v (and the Kepler tokens) as dataset columns
(kepler-encode-dataset), every row trained by lerobot-train at each training seed and scored by
lerobot-eval on unseen seeds, expert and random rows beside them. Several --demos counts: the largest on
every task, the others on --sweep-tasks (success against demonstrations). --search chooses each policy
type's learning rate and steps on validation seeds and writes DIR/recipes.json for --recipes. Writes
DIR/results.json, results.md, success_rate.png, rollout_strip_<task>.png. Rerun the same command to
resume: finished stages (a DONE.json in their folder) are kept; one made with other settings is refused,
naming the stage and what differs, unless --resume-anyway.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from lerobot_kepler.cli_args import (ArgumentParser, add_device, add_list, check_device, int_at_least, non_negative_int,
                                     positive_float, positive_int, run_cli)
from lerobot_kepler.closed_loop.config import OBJECT_TASKS, POLICIES, VALIDATION_SEED, StudyConfig

# Only light modules above: the study (MetaWorld, MuJoCo, LeRobot, torch) is imported once the arguments parse.
PROG = "kepler-closed-loop"
STAGE_FAILED = 1
SEARCH_LRS = (1e-5, 1e-4, 1e-3)
EXPERT_CHECK_FILE = "expert_check.json"


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description=__doc__)
    add_list(p, "--task", required=True, metavar="TASK", help="MetaWorld MT1 task(s), e.g. reach-v3")
    p.add_argument("--demos", type=int_at_least(2), nargs="+", help="expert demonstrations per task (several: the sweep)")
    p.add_argument("--train-steps", type=positive_int, help="lerobot-train steps of every row (default: each recipe's)")
    p.add_argument("--eval-episodes", type=positive_int, required=True, help="lerobot-eval episodes per task and policy")
    p.add_argument("--out", required=True, help="output folder (results.json, results.md, figures, every stage's folder)")
    add_device(p, what="every stage (training, encoding, evaluation)")
    p.add_argument("--size", type=int_at_least(16), default=64, help="camera frame size")
    p.add_argument("--episode-length", type=positive_int, default=200, help="eval steps before an episode fails")
    p.add_argument("--batch-size", type=positive_int, default=16, help="lerobot-train batch size")
    p.add_argument("--eval-batch-size", type=positive_int, default=5, help="envs per lerobot-eval batch")
    p.add_argument("--policies", nargs="+", default=list(POLICIES), help=f"subset of {list(POLICIES)}")
    p.add_argument("--train-seeds", type=positive_int, default=1, help=f"lerobot-train seeds per row on {list(OBJECT_TASKS)}")
    p.add_argument("--other-task-seeds", type=positive_int, default=None, help="... and on the other tasks (default: --train-seeds)")
    p.add_argument("--recipes", default=None, help="recipes.json of --search: each policy type's learning rate and steps")
    p.add_argument("--wall-clock-budget", type=positive_float, default=None,
                   help="also train every row for the steps its measured samples/s buys in this many seconds")
    p.add_argument("--sweep-tasks", nargs="+", default=None, help="tasks of the --demos sweep (default: every --task)")
    p.add_argument("--backbone-epochs", type=positive_int, default=10, help="kepler-pretrain-backbone epochs per task")
    p.add_argument("--encoder-epochs", type=positive_int, default=10, help="kepler-train epochs per task")
    p.add_argument("--kepler-train-args", default="", help="extra kepler-train options, e.g. \"--backbone vit_small_patch16_224\"")
    p.add_argument("--eval-seed", type=non_negative_int, default=None, help="first evaluation seed (default 100000)")
    p.add_argument("--search", action="store_true", help="choose each policy type's learning rate and steps; write recipes.json")
    p.add_argument("--search-lr", type=positive_float, nargs="+", default=list(SEARCH_LRS), help="learning rates of --search")
    p.add_argument("--search-steps", type=positive_int, nargs="+", default=None, help="step counts of --search (default: --train-steps)")
    p.add_argument("--validation-episodes", type=positive_int, default=20, help="--search episodes per cell")
    p.add_argument("--validation-seed", type=non_negative_int, default=None, help=f"first validation seed (default {VALIDATION_SEED})")
    p.add_argument("--expert-check", action="store_true", help="only the scripted expert's success rate on the evaluation seeds")
    p.add_argument("--tiny", action="store_true", help="tiny networks, 1 backbone/encoder epoch (tests)")
    p.add_argument("--tap-latents", action="store_true", help="record act_z_v's live latent during lerobot-eval")
    p.add_argument("--resume-anyway", action="store_true",
                   help="reuse finished stages even where they were made with other settings (refused by default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def study_config(args: argparse.Namespace) -> StudyConfig:
    """The parsed options as a StudyConfig (ValueError on a bad value, before any work)."""
    from lerobot_kepler.closed_loop import recipes

    if not args.demos:
        raise ValueError("--demos: required")
    extra = {"eval_seed": args.eval_seed} if args.eval_seed is not None else {}
    if args.validation_seed is not None:
        extra["validation_seed"] = args.validation_seed
    if args.recipes:
        extra.update(recipes=recipes.load(args.recipes), recipes_file=str(args.recipes))
    cfg = StudyConfig(tasks=args.task, demos=args.demos, train_steps=args.train_steps, eval_episodes=args.eval_episodes,
                      out=Path(args.out), device=args.device, size=args.size, episode_length=args.episode_length,
                      batch_size=args.batch_size, eval_batch_size=args.eval_batch_size, policies=args.policies,
                      backbone_epochs=args.backbone_epochs, encoder_epochs=args.encoder_epochs,
                      kepler_train_args=shlex.split(args.kepler_train_args), tiny=args.tiny, tap_latents=args.tap_latents,
                      progress=not args.no_progress, resume_anyway=args.resume_anyway, train_seeds=args.train_seeds,
                      other_task_seeds=args.other_task_seeds, wall_clock_budget=args.wall_clock_budget,
                      sweep_tasks=args.sweep_tasks, validation_episodes=args.validation_episodes, **extra)
    if args.search:
        if len(cfg.demos) > 1:
            raise ValueError("--search: one --demos count")
        if not (args.search_steps or args.train_steps):
            raise ValueError("--search: give --search-steps (or --train-steps)")
    else:
        recipes.check_steps(cfg)
    return cfg


def expert_check(args: argparse.Namespace) -> int:
    from lerobot_env_kepler.kepler_metaworld import canonical_task
    from lerobot_kepler.closed_loop.evaluate import expert_check as check

    first = args.eval_seed if args.eval_seed is not None else StudyConfig.eval_seed
    seeds = list(range(first, first + args.eval_episodes))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = [check(canonical_task(t), seeds, args.episode_length, args.size) for t in dict.fromkeys(args.task)]
    (out / EXPERT_CHECK_FILE).write_text(json.dumps(results, indent=1))
    for r in results:
        print(f"{r['task']}: expert {r['successes']}/{r['n']} ({100 * r['success_rate']:.0f}%), "
              f"at most {r['max_steps_to_success']} steps to success")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def work() -> int:
        if args.expert_check:
            return expert_check(args)
        cfg = study_config(args)
        check_device("--device", cfg.device)  # before any stage: every stage runs on it
        from lerobot_kepler.closed_loop.study import StageError, run

        try:
            if args.search:
                from lerobot_kepler.closed_loop import search

                cfg.out.mkdir(parents=True, exist_ok=True)
                result = search.run(cfg, args.search_lr, args.search_steps or [args.train_steps])
                print(json.dumps(result["recipes"], indent=1))
                return 0
            run(cfg)
        except StageError as err:  # keeps its lines: a failed CLI's log tail
            print(f"{PROG}: error: {err}", file=sys.stderr)
            return STAGE_FAILED
        print((cfg.out / "results.md").read_text())
        return 0

    return run_cli(PROG, work)


if __name__ == "__main__":
    sys.exit(main())
