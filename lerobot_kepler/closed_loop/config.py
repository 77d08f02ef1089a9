"""Configuration of the closed-loop study: one dataclass, and the policy recipes for `lerobot-train`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

POLICIES = ("act_state", "act_images", "act_z_v", "kepler_plugin")  # trained by lerobot-train
BASELINES = ("expert", "random")  # run on the same env and seeds, no training
DEMO_SEED = 0  # demonstrations try env seeds 0, 1, ...
EVAL_SEED = 100_000  # evaluation seeds 100000.. are disjoint from every demo seed (checked)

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
    demos: int
    train_steps: int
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

    def __post_init__(self):
        # Here, not at the top: the env module imports MetaWorld and MuJoCo, and kepler-closed-loop --help reads this file.
        from lerobot_env_kepler.kepler_metaworld import canonical_task

        self.tasks = list(dict.fromkeys(canonical_task(t) for t in self.tasks))  # a repeated --task runs once
        self.out = Path(self.out)
        if self.out.exists() and not self.out.is_dir():
            raise ValueError(f"--out {self.out}: is a file, not a folder")
        for name, value, low in [("--demos", self.demos, 2), ("--train-steps", self.train_steps, 1),
                                 ("--eval-batch-size", self.eval_batch_size, 1),
                                 ("--eval-episodes", self.eval_episodes, 1), ("--size", self.size, 16),
                                 ("--episode-length", self.episode_length, 1), ("--batch-size", self.batch_size, 1),
                                 ("--backbone-epochs", self.backbone_epochs, 1), ("--encoder-epochs", self.encoder_epochs, 1),
                                 ("--eval-seed", self.eval_seed, 0)]:
            if value < low:
                raise ValueError(f"{name} {value}: must be >= {low}")
        unknown = [p for p in self.policies if p not in POLICIES]
        if unknown:
            raise ValueError(f"--policies {unknown}: unknown; choose from {list(POLICIES)}")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ValueError(f"--device {self.device!r}: use cpu or cuda")

    @property
    def pretrain_backbone(self) -> bool:
        """A backbone named in kepler_train_args replaces the self-pretrained one."""
        return not any(a == "--backbone" or a.startswith("--backbone=") for a in self.kepler_train_args)

    def act_args(self) -> list[str]:
        return ACT_TINY_ARGS if self.tiny else ACT_ARGS

    def kepler_policy_args(self) -> list[str]:
        return KEPLER_POLICY_TINY_ARGS if self.tiny else KEPLER_POLICY_ARGS

    def task_dir(self, task: str) -> Path:
        return self.out / task
