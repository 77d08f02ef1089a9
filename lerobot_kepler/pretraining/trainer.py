"""`pretrain_backbone(PretrainConfig) -> Path`: LeJEPA pretraining of a timm ViT on robot camera frames.

Frames of the train groups are decoded once into uint8 memory (frame_set.py); every step draws
multi-crop views (crops.py), embeds them (modeling_pretrain.py) and minimises LeJEPA's loss
(losses/lejepa.py). AdamW, linear warm-up then cosine decay, bf16 autocast where the device has
native bf16, DDP through Hugging Face accelerate (`accelerate launch -m lerobot_kepler.pretraining.cli`);
the batch size is global and SIGReg sees the global batch.

Output folder: model.safetensors + config.json + README.md (a timm hub folder, export.py),
pretrain_log.jsonl (one line per epoch: loss terms, lr, RankMe of held-out embeddings,
throughput; epoch 0 is the start), pretrain_config.json, checkpoint/ (exact resume after a kill).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import torch
from accelerate import Accelerator

from lerobot_kepler.engine.checkpoint import load_checkpoint
from lerobot_kepler.engine.loop import EpochRunner, new_state
from lerobot_kepler.engine.step import autocast, update
from lerobot_kepler.losses.sigreg import SlicedEppsPulley
from lerobot_kepler.losses.lejepa import lejepa_terms
from lerobot_kepler.metrics import rankme
from lerobot_kepler.spec.run_config import NON_RESULT_FIELDS
from lerobot_kepler.pretraining.configuration_pretrain import PretrainConfig
from lerobot_kepler.pretraining.export import EXPORT_FILES, WEIGHTS_FILE, export_backbone
from lerobot_kepler.pretraining.frame_set import FrameSet, load_frames
from lerobot_kepler.pretraining.modeling_pretrain import LeJEPANet, create_vit, local_view_size
from lerobot_kepler.pretraining.crops import MultiCrop, frame_seeds
from lerobot_kepler.model.backbone import IMAGENET_MEAN, IMAGENET_STD, resolve_precision

logger = logging.getLogger(__name__)

LOG_FILE, CONFIG_FILE = "pretrain_log.jsonl", "pretrain_config.json"


def learning_rate(step: int, total: int, warmup: int, peak: float) -> float:
    """Linear warm-up from 0 over `warmup` steps, then cosine decay to 0 at `total` (the schedule of LeJEPA's minimal reference)."""
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return peak * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


def normalise(frames: torch.Tensor) -> torch.Tensor:
    """uint8 [B, 3, S, S] -> ImageNet-normalised float, as the frozen backbone preprocesses."""
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (frames.float() / 255 - mean) / std


@torch.no_grad()
def embed_frames(net: LeJEPANet, frames: torch.Tensor, device, batch: int = 256) -> torch.Tensor:
    """Mean-pooled patch tokens [N, D] (float32, on CPU) of uint8 frames, in eval mode."""
    was_training = net.training
    net.eval()
    out = [net.embed(normalise(chunk).to(device)).float().cpu() for chunk in frames.split(batch)]
    net.train(was_training)
    return torch.cat(out) if out else torch.empty(0, net.vit.embed_dim)


def _fingerprint(cfg: PretrainConfig) -> dict:
    return {k: v for k, v in json.loads(json.dumps(cfg.to_dict())).items() if k not in NON_RESULT_FIELDS}


def _check_out(cfg: PretrainConfig, out: Path) -> None:
    if (out / WEIGHTS_FILE).exists() and not cfg.overwrite:
        raise FileExistsError(f"{out / WEIGHTS_FILE}: a finished backbone is already here; "
                              "use another --out or pass --overwrite to replace it")


def pretrain_backbone(cfg: PretrainConfig) -> Path:
    """Pretrain; returns the output folder (a timm hub folder, see the module docstring)."""
    accelerator = Accelerator(cpu=not torch.cuda.is_available())
    out = Path(cfg.out)
    _check_out(cfg, out)
    world, rank, device = accelerator.num_processes, accelerator.process_index, accelerator.device
    if cfg.batch_size % world:
        raise ValueError(f"batch_size {cfg.batch_size} must be divisible by the {world} processes")

    torch.manual_seed(cfg.seed)  # backbone (when from scratch) and projector initialisation
    vit, architecture, arch_kwargs = create_vit(cfg)
    net = LeJEPANet(vit, cfg.proj_hidden, cfg.proj_dim)
    frames: FrameSet = load_frames(cfg.datasets, cfg.image_size, cfg.video_keys, cfg.max_frames, cfg.rankme_frames,
                                   progress=cfg.progress and accelerator.is_main_process)
    crops = MultiCrop(cfg.image_size, local_view_size(cfg, net.patch_size), cfg.num_global, cfg.num_local,
                      cfg.global_scale, cfg.local_scale, cfg.hflip)
    sigreg = SlicedEppsPulley(num_slices=cfg.sigreg_slices).to(device)
    precision = resolve_precision(cfg.precision)  # the frozen backbone's rule, so both agree on a machine
    net.to(device)

    optimizer = torch.optim.AdamW(net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    out.mkdir(parents=True, exist_ok=True)
    state = load_checkpoint(out, net, optimizer) if cfg.resume else None
    if state is not None and state["fingerprint"] != _fingerprint(cfg):
        raise ValueError(f"{out / 'checkpoint'}: made by another pretraining config; use another --out or --no-resume")
    if state is None:
        start = {"epoch": 0, "rankme_heldout": rankme(embed_frames(net, frames.held_out, device).numpy())
                 if len(frames.held_out) > 1 else None}
        state = new_state(_fingerprint(cfg), history=[start])
    if accelerator.is_main_process:
        (out / CONFIG_FILE).write_text(json.dumps(cfg.to_dict(), indent=2, sort_keys=True) + "\n")
    model, optimizer = accelerator.prepare(net, optimizer)

    n = len(frames.train)
    batch_size = min(cfg.batch_size, n - n % world)  # tiny data: one step of all frames
    if batch_size < 2 * world:
        raise ValueError(f"{cfg.datasets}: {n} train frames; LeJEPA's batch statistics need at least {2 * world}")
    steps_per_epoch = n // batch_size
    total_steps = cfg.epochs * steps_per_epoch
    warmup = min(total_steps, round(cfg.warmup_epochs * steps_per_epoch))
    logger.info("pretraining %s on %d train frames (%d held out), %d steps/epoch of %d, %d processes, %s",
                cfg.backbone, n, len(frames.held_out), steps_per_epoch, batch_size, world, precision)
    for source in frames.sources:
        logger.info("  %s", source)

    def batches(epoch: int, start: int):
        """This process's share of each global batch of the epoch, as multi-crop views (seeded per frame)."""
        order = np.random.default_rng([cfg.seed, epoch]).permutation(n)
        seeds = frame_seeds(cfg.seed, epoch, n)
        for i in range(start, steps_per_epoch):
            rows = np.array_split(order[i * batch_size : (i + 1) * batch_size], world)[rank]
            yield crops(frames.train[rows], seeds[rows])

    def step(views: tuple, global_step: int) -> tuple[dict, dict]:
        global_views, local_views = views
        lr = learning_rate(global_step, total_steps, warmup, cfg.learning_rate)
        for group in optimizer.param_groups:
            group["lr"] = lr
        with autocast(device, precision):
            _, proj = model(global_views.to(device), None if local_views is None else local_views.to(device))
        terms = lejepa_terms(proj.float(), cfg.num_global, sigreg, global_step, cfg.lam)
        update(optimizer, terms["loss"], accelerator.backward)
        return terms, {"lr": lr}

    def epoch_end() -> dict:
        held = embed_frames(net, frames.held_out, device)
        return {"rankme_heldout": rankme(held.numpy()) if len(held) > 1 else None, "precision": precision}

    model.train()
    runner = EpochRunner(accelerator, out, net, optimizer, cfg.epochs, steps_per_epoch, batch_size, LOG_FILE,
                         "kepler-pretrain-backbone", cfg.checkpoint_every, cfg.progress)
    state = runner.run(state, batches, step, epoch_end)
    if accelerator.is_main_process:
        for name in EXPORT_FILES:  # --overwrite: the old backbone goes only now that the new one is trained
            (out / name).unlink(missing_ok=True)
        export_backbone(net.vit, cfg, architecture, arch_kwargs, {"sources": frames.sources, "last_epoch": state["history"][-1]})
    accelerator.wait_for_everyone()
    return out

