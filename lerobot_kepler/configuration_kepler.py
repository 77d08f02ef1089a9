"""`KeplerConfig`: the dataclass that fully determines a Kepler encoder.

A checkpoint's `config.json` is `KeplerConfig.to_dict()`; `from_dict` refuses unknown versions and
unknown fields rather than guessing. Paper defaults (Experiments, "Training results"): d=256, M=8
queries, L=2 blocks, 8 heads, over 196 vision + 8 motor + 13 ee tokens.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_kepler.features import EE_WINDOW_ROWS
from lerobot_kepler.packet import EE_CHANNELS
from lerobot_kepler.robots import MOTOR_CHANNELS, MOTOR_ROWS

CONFIG_VERSION = 1
CONFIG_NAME = "config.json"
MODEL_TYPE = "kepler_encoder"


@dataclass
class KeplerConfig:
    # Frozen vision backbone (timm). `backbone_weights`: None = random init seeded by `backbone_seed`,
    # else a hub repo id or a local .safetensors file / folder holding model.safetensors.
    backbone: str = "vit_base_patch16_224"
    backbone_kwargs: dict = field(default_factory=dict)  # timm.create_model overrides (depth, embed_dim, ...)
    backbone_weights: str | None = None
    backbone_seed: int = 0
    image_size: int = 224
    vision_dim: int | None = None  # backbone token width; None = read off the backbone when built
    # Fuser (eqs. (4)-(9)).
    dim: int = 256
    num_queries: int = 8
    depth: int = 2
    heads: int = 8
    ffn_mult: int = 4
    # Token grids (Table "chunk packet").
    motor_rows: int = MOTOR_ROWS
    motor_channels: int = MOTOR_CHANNELS
    ee_rows: int = EE_WINDOW_ROWS
    ee_channels: int = EE_CHANNELS
    config_version: int = CONFIG_VERSION

    def __post_init__(self):
        if self.dim % self.heads:
            raise ValueError(f"dim={self.dim} must be divisible by heads={self.heads}")

    @classmethod
    def tiny(cls, **overrides) -> "KeplerConfig":
        """A small randomly initialised ViT (196 tokens of width 192, 2 blocks) and d=64: tests and the demo."""
        base = dict(backbone="vit_tiny_patch16_224", backbone_kwargs={"depth": 2}, dim=64, heads=8)
        return cls(**{**base, **overrides})

    def to_dict(self) -> dict:
        return {"model_type": MODEL_TYPE, **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "KeplerConfig":
        data = dict(data)
        if data.pop("model_type", MODEL_TYPE) != MODEL_TYPE:
            raise ValueError(f"{source}: not a Kepler encoder config (model_type={data.get('model_type')!r})")
        version = data.get("config_version")
        if version != CONFIG_VERSION:
            raise ValueError(f"{source}: unknown config_version {version!r}; this lerobot-kepler reads {CONFIG_VERSION}")
        known = {f.name for f in dataclasses.fields(cls)}
        if unknown := sorted(set(data) - known):
            raise ValueError(f"{source}: unknown config fields {unknown}")
        return cls(**data)

    def save(self, directory: str | Path) -> Path:
        path = Path(directory) / CONFIG_NAME
        path.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")
        return path

    @classmethod
    def load(cls, directory: str | Path) -> "KeplerConfig":
        path = Path(directory) / CONFIG_NAME
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: cannot read encoder config ({err})") from err
        return cls.from_dict(data, source=str(path))
