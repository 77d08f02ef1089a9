"""`PretrainConfig`: everything that determines a LeJEPA backbone pretraining run.

Defaults are LeJEPA's (its paper and its minimal reference implementation, rbalestr-lab/lejepa;
"the reference" below): AdamW lr 2e-3 at batch 256 (scaled linearly with the
batch), weight decay 0.05, 1 epoch of linear warm-up then cosine decay, projector MLP
D -> 2048 -> 2048 -> 16 with BatchNorm, bf16 autocast; view counts and lambda live with the loss
(losses/lejepa.py). The backbone is the paper's ViT-B/16 at 224 px unless told otherwise.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_kepler.cli_args import PRECISIONS  # one list with the --precision flag of kepler-train and here
from lerobot_kepler.losses.lejepa import GLOBAL_SCALE, GLOBAL_VIEWS, LEJEPA_LAMBDA, LOCAL_SCALE, LOCAL_VIEWS

# Local crops are rendered at 96/224 of the global size, the multi-crop ratio of DINO and LeJEPA.
LOCAL_SIZE_RATIO = 96 / 224


@dataclass
class PretrainConfig:
    datasets: list[str]  # LeRobot dataset folders, or folders of them
    out: str
    backbone: str = "vit_base_patch16_224"  # any timm ViT name
    backbone_weights: str | None = None  # start from these weights (file, folder, hub repo); None = from scratch
    model_kwargs: dict = field(default_factory=dict)  # timm.create_model overrides (depth, embed_dim, patch_size, ...)
    image_size: int = 224  # global views; the encoder's KeplerEncoderConfig(image_size=...) must match
    local_size: int | None = None  # local views; None = LOCAL_SIZE_RATIO of image_size, a multiple of the patch
    epochs: int = 100
    batch_size: int = 256  # global batch (all processes together)
    lr: float | None = None  # None = 2e-3 * batch_size / 256 (the reference: 2e-3 at batch 256)
    weight_decay: float = 0.05  # the reference's
    warmup_epochs: float = 1.0  # the reference: one epoch of linear warm-up, then cosine
    seed: int = 0
    num_global: int = GLOBAL_VIEWS
    num_local: int = LOCAL_VIEWS
    global_scale: tuple[float, float] = GLOBAL_SCALE
    local_scale: tuple[float, float] = LOCAL_SCALE
    # LeJEPA flips half the views; robot state is not mirror-symmetric (a mirrored arm is another joint
    # configuration), so invariance to flips would erase what the downstream probes read. Off by default.
    hflip: float = 0.0
    lam: float = LEJEPA_LAMBDA
    proj_hidden: int = 2048  # the reference: MLP(512, [2048, 2048, proj_dim]) with BatchNorm
    proj_dim: int = 16  # the reference's recommended proj_dim
    sigreg_slices: int = 256  # the reference: 256 random directions per step
    video_keys: list[str] | None = None  # cameras to read; None = all of each dataset's cameras
    max_frames: int | None = None  # evenly spaced subset of the train frames (short runs, the demo)
    rankme_frames: int = 1024  # held-out frames embedded for the per-epoch RankMe
    precision: str = "auto"  # "auto": bf16 autocast where the device has native bf16, else fp32
    checkpoint_every: int | None = None  # steps between checkpoints (always at each epoch end)
    resume: bool = True
    overwrite: bool = False  # replace a finished backbone in `out`
    progress: bool = True

    def __post_init__(self):
        self.datasets = [str(d) for d in ([self.datasets] if isinstance(self.datasets, (str, Path)) else self.datasets)]
        self.out = str(self.out)
        self.global_scale, self.local_scale = tuple(self.global_scale), tuple(self.local_scale)
        import timm  # here, not at the top: the CLI parses its arguments before this import

        if ":" not in self.backbone and not timm.is_model(self.backbone):  # hf-hub:/local-dir: names resolve later
            raise ValueError(f"backbone {self.backbone!r} is not a timm model name (see timm.list_models('vit_*'))")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        for name in ("image_size", "epochs", "batch_size", "num_global", "proj_hidden", "proj_dim", "sigreg_slices"):
            minimum = 0 if name == "epochs" else 1
            if getattr(self, name) < minimum:
                raise ValueError(f"{name} must be >= {minimum}, got {getattr(self, name)}")
        patch = self.patch_size()
        for name in ("image_size", "local_size"):
            size = getattr(self, name)
            if patch and size is not None and size % patch:
                raise ValueError(f"{name.replace('_', '-')} {size} is not a multiple of the backbone's patch size {patch} "
                                 f"({self.backbone}{', patch_size from model_kwargs' if 'patch_size' in self.model_kwargs else ''}); "
                                 f"use e.g. {max(patch, size // patch * patch)} or {(size // patch + 1) * patch}")
        if self.num_local < 0:
            raise ValueError(f"num_local must be >= 0, got {self.num_local}")
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam (LeJEPA's lambda) must lie in [0, 1], got {self.lam}")
        for name in ("global_scale", "local_scale"):
            low, high = getattr(self, name)
            if not 0.0 < low <= high <= 1.0:
                raise ValueError(f"{name} must be 0 < low <= high <= 1, got {(low, high)}")

    @classmethod
    def tiny(cls, **overrides) -> PretrainConfig:
        """A ViT small enough to pretrain in minutes on 2 CPU cores (tests, the demo): vit_tiny's width
        192, 4 blocks, 8 px patches at 64 px (64 tokens), projector 192 -> 512 -> 512 -> 16."""
        base = dict(backbone="vit_tiny_patch16_224", model_kwargs={"depth": 4, "patch_size": 8}, image_size=64,
                    proj_hidden=512, batch_size=64, epochs=10)
        return cls(**{**base, **overrides})

    def patch_size(self) -> int | None:
        """The ViT's patch side: model_kwargs' patch_size, else the `patchN` of the timm name (None when neither
        says, e.g. a hub or local-dir name: timm checks the size when it builds the model)."""
        if "patch_size" in self.model_kwargs:
            return int(self.model_kwargs["patch_size"])
        match = re.search(r"patch(\d+)", self.backbone)
        return int(match.group(1)) if match else None

    @property
    def learning_rate(self) -> float:
        return self.lr if self.lr is not None else 2e-3 * self.batch_size / 256

    def kepler_config_fields(self) -> dict:
        """KeplerEncoderConfig fields that put this run's backbone under a Kepler encoder."""
        return {"backbone": self.backbone, "backbone_kwargs": dict(self.model_kwargs), "image_size": self.image_size,
                "backbone_weights": self.out}

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
