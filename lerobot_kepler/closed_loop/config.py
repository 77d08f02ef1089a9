"""Configuration of the closed-loop study: one dataclass, the env seed ranges, and the per-policy
`lerobot-train` network sizes (the rows are `rows.py`'s, the learning rates and steps `recipes.py`'s)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from lerobot_kepler.closed_loop.rows import BASELINES, POLICIES  # noqa: F401  (BASELINES: public here, as before)

# Three disjoint env seed ranges (checked: evaluate.check_seed_ranges): demonstrations try 0, 1, ...;
# the recipe search scores on 50000..; the study's table on 100000...
DEMO_SEED = 0
VALIDATION_SEED = 50_000
EVAL_SEED = 100_000
TRAIN_SEED = 1000  # lerobot-train --seed of a row's first training seed; seed k is TRAIN_SEED + k
# Tasks whose success depends on where an object is (the camera must find it): 3 training seeds or more.
OBJECT_TASKS = ("coffee-button-v3", "coffee-push-v3", "pick-place-v3", "hammer-v3")

# ACT sized for a CPU (LeRobot's defaults: dim 512, 4 encoder layers, chunk 100); ResNet-18 from scratch
# because no ImageNet weights can be downloaded here.
ACT_ARGS = ["--policy.pretrained_backbone_weights=null", "--policy.dim_model=256", "--policy.dim_feedforward=1024",
            "--policy.n_encoder_layers=2", "--policy.n_decoder_layers=1", "--policy.chunk_size=20",
            "--policy.n_action_steps=20"]
# The tiny network of the end-to-end test (tests/closed_loop/test_study.py): seconds per step on a CPU.
ACT_TINY_ARGS = ["--policy.pretrained_backbone_weights=null", "--policy.dim_model=32", "--policy.n_heads=2",
                 "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
                 "--policy.latent_dim=8", "--policy.chunk_size=4", "--policy.n_action_steps=4"]
KEPLER_POLICY_ARGS = ["--policy.chunk_size=20", "--policy.n_action_steps=20"]
KEPLER_POLICY_TINY_ARGS = ["--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.hidden_dim=32"]


@dataclass
class StudyConfig:
    tasks: list[str]
    demos: int | list[int]  # demonstrations per task; several counts: the data-efficiency sweep (the largest is the table's)
    train_steps: int | None  # steps of every row (equal steps); None: each row its recipe's steps
    eval_episodes: int
    out: Path
    device: str = "cpu"
    size: int = 64  # camera frames (square); the tiny Kepler backbone's input size
    episode_length: int = 200  # eval steps before an episode counts as failed
    batch_size: int = 16
    eval_batch_size: int = 5  # envs per lerobot-eval batch: one policy / z_v call serves them all
    policies: list[str] = field(default_factory=lambda: list(POLICIES))
    backbone_epochs: int = 10  # kepler-pretrain-backbone (LeJEPA) epochs on the train split's frames
    encoder_epochs: int = 10  # kepler-train epochs
    kepler_train_args: list[str] = field(default_factory=list)  # any kepler-train option; --backbone skips pretraining
    tiny: bool = False  # tiny networks (the tests)
    tap_latents: bool = False  # record act_z_v's live latent during lerobot-eval (the equality test)
    eval_seed: int = EVAL_SEED
    progress: bool = True
    resume_anyway: bool = False  # reuse finished stages made with other settings (stages.reusable)
    train_seeds: int = 1  # lerobot-train seeds per row on OBJECT_TASKS
    other_task_seeds: int | None = None  # ... and on the other tasks (None: train_seeds)
    recipes: dict = field(default_factory=dict)  # {type: {"optimizer_lr", "steps"}} (recipes.py); {} = presets
    recipes_file: str | None = None
    wall_clock_budget: float | None = None  # seconds of training per row: the equal wall-clock budget (budget.py)
    sweep_tasks: list[str] | None = None  # tasks of the data-efficiency sweep (None: every task)
    validation_episodes: int = 20  # the recipe search's episodes, on seeds VALIDATION_SEED..
    validation_seed: int = VALIDATION_SEED
    _main_demos: int | None = None  # the table's demonstration count, where this config is a sweep point

    def __post_init__(self):
        # Here, not at the top: the env module imports MetaWorld and MuJoCo, and kepler-closed-loop --help reads this file.
        from lerobot_env_kepler.kepler_metaworld import canonical_task

        self.tasks = list(dict.fromkeys(canonical_task(t) for t in self.tasks))  # a repeated --task runs once
        if self.sweep_tasks is not None:
            self.sweep_tasks = list(dict.fromkeys(canonical_task(t) for t in self.sweep_tasks))
            outside = [t for t in self.sweep_tasks if t not in self.tasks]
            if outside:
                raise ValueError(f"--sweep-tasks {outside}: not among --task {self.tasks}")
        self.demos = sorted(set([self.demos] if isinstance(self.demos, int) else self.demos))
        if self.tiny:  # the tiny networks train one epoch each; recorded so, results.json states what ran
            self.backbone_epochs = self.encoder_epochs = 1
        self.out = Path(self.out)
        if self.out.exists() and not self.out.is_dir():
            raise ValueError(f"--out {self.out}: is a file, not a folder")
        for name, value, low in [*[("--demos", d, 2) for d in self.demos], ("--train-steps", self.train_steps or 1, 1),
                                 ("--eval-batch-size", self.eval_batch_size, 1),
                                 ("--eval-episodes", self.eval_episodes, 1), ("--size", self.size, 16),
                                 ("--episode-length", self.episode_length, 1), ("--batch-size", self.batch_size, 1),
                                 ("--backbone-epochs", self.backbone_epochs, 1), ("--encoder-epochs", self.encoder_epochs, 1),
                                 ("--eval-seed", self.eval_seed, 0), ("--train-seeds", self.train_seeds, 1),
                                 ("--other-task-seeds", self.other_task_seeds or 1, 1),
                                 ("--validation-episodes", self.validation_episodes, 1)]:
            if value < low:
                raise ValueError(f"{name} {value}: must be >= {low}")
        if self.wall_clock_budget is not None and not self.wall_clock_budget > 0:
            raise ValueError(f"--wall-clock-budget {self.wall_clock_budget}: must be > 0 seconds")
        unknown = [p for p in self.policies if p not in POLICIES]
        if unknown:
            raise ValueError(f"--policies {unknown}: unknown; choose from {list(POLICIES)}")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ValueError(f"--device {self.device!r}: use cpu or cuda")

    @property
    def n_demos(self) -> int:
        """The demonstrations of this run: the largest count (the table's); `at_demos` gives the others."""
        return self.demos[-1]

    def at_demos(self, n: int) -> StudyConfig:
        """This study at `n` demonstrations (one point of the sweep): its own folders, the same seeds."""
        return replace(self, demos=[n], sweep_tasks=None, _main_demos=self.n_demos)

    def seeds_for(self, task: str) -> int:
        """Training seeds of a row on `task`."""
        return self.train_seeds if task in OBJECT_TASKS or self.other_task_seeds is None else self.other_task_seeds

    @property
    def pretrain_backbone(self) -> bool:
        """A backbone named in kepler_train_args replaces the self-pretrained one."""
        return not any(a == "--backbone" or a.startswith("--backbone=") for a in self.kepler_train_args)

    def act_args(self) -> list[str]:
        return ACT_TINY_ARGS if self.tiny else ACT_ARGS

    def kepler_policy_args(self) -> list[str]:
        return KEPLER_POLICY_TINY_ARGS if self.tiny else KEPLER_POLICY_ARGS

    def task_dir(self, task: str) -> Path:
        """out/<task> for the table's demonstration count; out/demos_sweep/<n>/<task> for a sweep point."""
        if self._main_demos is None or self._main_demos == self.n_demos:
            return self.out / task
        return self.out / "demos_sweep" / str(self.n_demos) / task
