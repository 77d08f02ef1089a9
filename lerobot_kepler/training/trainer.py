"""`train(TrainConfig) -> Path`: the Kepler encoder's training loop on cached backbone tokens.

Defaults are the paper's (Experiments, "Training results"): AdamW, lr 1e-3, weight decay 1e-4,
batch 256, 40 epochs, d=256, M=8, L=2, 8 heads, frozen ViT-B/16. One or many converted datasets
train one embodiment-agnostic encoder; only train groups of the split are used (held-out rows are
read for the RankMe monitor only). Multi-process (DDP) runs through Hugging Face accelerate:
`accelerate launch --num_processes N -m lerobot_kepler.training.cli ...` (or torchrun); the
batch size is the global batch and every loss term is its global-batch value (objective.py). The
feature cache is filled by all ranks together, each its share of the shards (training/cache/launch.py).

Speed (bench/training.py): each step is `engine.step.train_step` (bf16 autocast where native, fused
AdamW); batches are gathered from the memory-mapped cache on a background thread (`data.prefetch`,
pinned memory and non-blocking copies on a GPU); the loss terms stay on the device and are read
(one host sync) every LOG_EVERY steps, at checkpoints and at epoch ends only (`engine.loop`, the epoch runner
both trainers share).

Output folder: pretrained_model/ (KeplerEncoder.from_pretrained; its config records the datasets, cameras,
frame sizes and robot types it was trained on (`trained_on`); plus monitor.safetensors/.json, the
predictor heads and EMA target for lerobot_kepler.monitor), train_log.jsonl (one line per
epoch: every loss term, the held-out latent health of training/health.py (RankMe of backbone
tokens, z and z_v, ridge R^2 of z_v on motor, spreads of z, z_v and each EMA target), EMA momentum,
throughput), checkpoint/
(exact resume), train_config.json, feature_cache/ (unless `cache` points elsewhere).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from accelerate import Accelerator
from accelerate.utils import InitProcessGroupKwargs

from lerobot_kepler.model.backbone import PRECISIONS, resolve_precision
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.data.datasets import find_datasets
from lerobot_kepler.data.provenance import frame_size, read_info, token_camera, video_keys
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.spec.run_config import NON_RESULT_FIELDS, TRAIN_CONFIG
from lerobot_kepler.model.predictors import save_predictors
from lerobot_kepler.training.cache.launch import COLLECTIVE_TIMEOUT, cache_features
from lerobot_kepler.engine.checkpoint import LOG_FILE, PRETRAINED_DIR, check_out, load_checkpoint
from lerobot_kepler.training.data import SCENE_AUTO, CachedRows, budget_subset, epoch_order, prefetch, resolve_scene
from lerobot_kepler.training.health import heldout_health, sample_rows
from lerobot_kepler.engine.loop import EpochRunner, new_state
from lerobot_kepler.training.objective import DEFAULT_OBJECTIVE, KeplerObjective, ObjectiveConfig
from lerobot_kepler.engine.step import make_optimizer, token_dtype, train_step
from lerobot_kepler.training.vision_only_views import ViewsObjective

logger = logging.getLogger(__name__)

# "vision_only": the paper's control (state permanently masked, same objective); "vision_only_views":
# the same fuser trained by LeJEPA multi-view crops of the vision stream (training/vision_only_views.py).
VARIANTS = ("fused", "vision_only", "vision_only_views")


@dataclass
class TrainConfig:
    datasets: list[str]  # converted dataset folders, or folders of them (the converter's output)
    out: str
    cache: str | None = None  # feature cache folder; default <out>/feature_cache
    epochs: int = 40
    batch_size: int = 256  # global batch (all processes together)
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    variant: str = "fused"  # see VARIANTS
    robots: list[str] | None = None  # specialists: train on these robot types only
    budget_frames: int | None = None  # data-budget-matched control: a random subset of this many train rows
    budget_like_robots: list[str] | None = None  # ... sized like the train rows of these robots
    encoder: dict = field(default_factory=dict)  # KeplerEncoderConfig fields (backbone, backbone_weights, dim, ...)
    tiny: bool = False  # start from KeplerEncoderConfig.tiny() (tests, demo) instead of the paper's sizes
    # The column read as the scene modality (data.resolve_scene): "auto" = observation.scene_state where a
    # dataset has it, "none" = no scene, or a column name (observation.environment_state for PushT's keypoints).
    scene_feature: str = SCENE_AUTO
    objective: ObjectiveConfig = field(default_factory=lambda: ObjectiveConfig.named(DEFAULT_OBJECTIVE))
    rankme_rows: int = 4096  # held-out (and train, for the ridge fit) rows of the per-epoch health monitor
    precision: str = "auto"  # the training step's: "auto" = bf16 where native (backbone.resolve_precision), "bf16", "fp32"
    checkpoint_every: int | None = None  # steps between checkpoints (always at the end of an epoch)
    resume: bool = True
    progress: bool = True
    overwrite: bool = False  # may replace a finished pretrained_model/ of another run (checkpoint.check_out)

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        # epochs=0 (API only; kepler-train asks for >= 1) exports the run's own untrained start: the control
        # every learning claim is measured against. Other counts of 0 fail late or train nothing.
        if self.epochs < 0:
            raise ValueError(f"epochs must be >= 0, got {self.epochs}")
        if self.precision not in ("auto", *PRECISIONS):
            raise ValueError(f"precision must be one of {('auto', *PRECISIONS)}, got {self.precision!r}")
        for name in ("batch_size", "rankme_rows", "budget_frames", "checkpoint_every"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if isinstance(self.objective, dict):
            self.objective = ObjectiveConfig(**self.objective)
        # Paths are kept as strings so the config is JSON (train_config.json, checkpoint fingerprint).
        self.datasets = [str(d) for d in ([self.datasets] if isinstance(self.datasets, (str, Path)) else self.datasets)]
        self.out = str(self.out)
        self.cache = None if self.cache is None else str(self.cache)

    def step_precision(self) -> str:
        """The training step's precision. "auto" is bf16 where native, except for `tiny` runs: on CPU,
        bf16 autocast pays off for the paper-size step (ViT-B tokens, d=256, batch 256: bench/training.py)
        but costs more than it saves on small ones (the demo's d=64 step, CPU: 300 vs 950 samples/s)."""
        if self.precision == "auto" and self.tiny:
            return "fp32"
        return resolve_precision(self.precision)

    def encoder_config(self) -> KeplerEncoderConfig:
        return KeplerEncoderConfig.tiny(**self.encoder) if self.tiny else KeplerEncoderConfig(**self.encoder)

    def to_dict(self) -> dict:
        return {**dataclasses.asdict(self), "objective": self.objective.to_dict()}


def _train_rows(cfg: TrainConfig, rows: CachedRows) -> np.ndarray:
    train_rows = rows.select(held_out=False, robots=cfg.robots)
    budget = cfg.budget_frames
    if cfg.budget_like_robots:
        budget = len(rows.select(held_out=False, robots=cfg.budget_like_robots))
    if budget is not None:
        train_rows = budget_subset(train_rows, budget, cfg.seed)
    if len(train_rows) == 0:
        raise ValueError(f"no train rows in {cfg.datasets} for robots={cfg.robots}")
    return train_rows


def trained_on(roots: list[Path], rows: CachedRows, train_rows: np.ndarray) -> dict:
    """The encoder config's TRAINED_ON fields for the datasets of `roots` that give `train_rows`: their names
    (folder names), each one's token camera and its frame size [H, W] (meta/info.json), and the rows' robot
    types; sorted, distinct."""
    used = {rows.names[i] for i in np.unique(rows.dataset_id[train_rows])}
    infos = [read_info(root) for root in roots if root.name in used]
    cameras = [token_camera(video_keys(info)) for info in infos]
    return {"trained_datasets": sorted(used),
            "trained_camera_keys": sorted(set(cameras)),
            "trained_frame_sizes": sorted({tuple(frame_size(info, key)) for info, key in zip(infos, cameras)}),
            "trained_robot_types": sorted({str(r) for r in np.unique(rows.robot_type[train_rows])})}


def _fingerprint(cfg: TrainConfig) -> dict:
    # scene_feature enters only when set: a run checkpointed before the option existed resumes
    fingerprint = {k: v for k, v in cfg.to_dict().items() if k not in NON_RESULT_FIELDS}
    if fingerprint["scene_feature"] == SCENE_AUTO:
        del fingerprint["scene_feature"]
    return fingerprint


def train(cfg: TrainConfig) -> Path:
    """Train an encoder; returns <out>/pretrained_model (loadable with KeplerEncoder.from_pretrained)."""
    # The ranks wait for each other inside the caching, for as long as the slowest rank's shards take.
    accelerator = Accelerator(cpu=not torch.cuda.is_available(),
                              kwargs_handlers=[InitProcessGroupKwargs(timeout=COLLECTIVE_TIMEOUT)])
    out = Path(cfg.out)
    check_out(out, _fingerprint(cfg), cfg.resume, cfg.overwrite)  # before any work: never lose a finished run
    out.mkdir(parents=True, exist_ok=True)
    world, rank = accelerator.num_processes, accelerator.process_index
    if cfg.batch_size % world:
        raise ValueError(f"batch_size {cfg.batch_size} must be divisible by the {world} processes")

    roots = find_datasets(cfg.datasets)
    scene_feature, scene_dim = resolve_scene(cfg.scene_feature, roots)
    torch.manual_seed(cfg.seed)  # fuser and predictor-head initialisation
    encoder = KeplerEncoder(dataclasses.replace(cfg.encoder_config(), scene_dim=scene_dim))
    objective = (ViewsObjective if cfg.variant == "vision_only_views" else KeplerObjective)(encoder.fuser, cfg.objective)
    cache_dir = Path(cfg.cache) if cfg.cache else out / "feature_cache"
    encoder.backbone.to(accelerator.device)  # caching runs the backbone on the accelerator when there is one
    # Every rank caches its share of the token shards (cache.launch); all ranks leave it with the cache complete.
    cache_features(cfg.datasets, cache_dir, encoder.backbone, progress=cfg.progress)
    rows = CachedRows(cache_dir, [r.name for r in roots], scene_feature, scene_dim)
    train_rows = _train_rows(cfg, rows)
    for name, value in trained_on(roots, rows, train_rows).items():  # saved with the encoder's config
        setattr(encoder.config, name, [list(v) for v in value] if name == "trained_frame_sizes" else value)
    heldout = sample_rows(rows.select(held_out=True, robots=cfg.robots), cfg.rankme_rows, cfg.seed)
    health_fit = sample_rows(train_rows, cfg.rankme_rows, cfg.seed)

    if len(heldout) < 2:
        logger.warning("WARNING: the split of %s leaves %d held-out rows: the per-epoch held-out metrics will be empty "
                       "(check splits.csv)", cfg.datasets, len(heldout))
    optimizer = make_optimizer([p for p in objective.parameters() if p.requires_grad], cfg.lr, cfg.weight_decay)
    state = load_checkpoint(out, objective, optimizer) if cfg.resume else None
    if state is not None and state["fingerprint"] != _fingerprint(cfg):
        raise ValueError(f"{out / 'checkpoint'}: made by another training config; use another --out or --no-resume")
    state = state or new_state(_fingerprint(cfg))
    if accelerator.is_main_process:
        (out / TRAIN_CONFIG).write_text(json.dumps(cfg.to_dict(), indent=2, sort_keys=True) + "\n")
    model, optimizer = accelerator.prepare(objective, optimizer)

    batch_size = min(cfg.batch_size, len(train_rows) - len(train_rows) % world)  # tiny data: one step of all rows
    steps_per_epoch = len(train_rows) // batch_size
    total_steps = cfg.epochs * steps_per_epoch
    state_masked = cfg.variant != "fused"
    precision = cfg.step_precision()
    on_gpu = accelerator.device.type == "cuda"
    logger.info("training on %d rows (%d held out), %d steps/epoch of %d, %d processes, %d trainable parameters, %s, scene %s",
                len(train_rows), len(heldout), steps_per_epoch, batch_size, world, encoder.num_trainable_parameters(), precision,
                f"{scene_feature} ({scene_dim} entries)" if scene_dim else "off")

    def gather(order: np.ndarray, i: int) -> dict:
        """This process's share of the epoch's i-th global batch, on the device in the step's dtype."""
        rank_rows = np.array_split(order[i * batch_size : (i + 1) * batch_size], world)[rank]
        return rows.batch(rank_rows, accelerator.device, state_masked, dtype=token_dtype(precision), pin=on_gpu)

    def batches(epoch: int, start: int):
        return prefetch(functools.partial(gather, epoch_order(train_rows, cfg.seed, epoch)), range(start, steps_per_epoch))

    def step(batch: dict, global_step: int) -> tuple[dict, dict]:
        terms = train_step(model, optimizer, batch, global_step, precision, accelerator.backward)
        return terms, {"momentum": objective.update_target(global_step + 1, total_steps)}

    model.train()
    runner = EpochRunner(accelerator, out, objective, optimizer, cfg.epochs, steps_per_epoch, batch_size, LOG_FILE,
                         "kepler-train", cfg.checkpoint_every, cfg.progress)
    runner.run(state, batches, step, lambda: heldout_health(objective, rows, health_fit, heldout, accelerator.device, state_masked))
    pretrained = out / PRETRAINED_DIR
    if accelerator.is_main_process:
        encoder.save_pretrained(pretrained)
        # The heads h_k and the EMA target travel with the encoder: the invalid-state monitor scores with them.
        if isinstance(objective, KeplerObjective):  # the multi-view control has no heads or EMA target
            save_predictors(pretrained, objective.predictors())
    accelerator.wait_for_everyone()
    return pretrained

