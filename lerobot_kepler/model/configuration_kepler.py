"""`KeplerEncoderConfig`: the dataclass that fully determines a Kepler encoder.

A checkpoint's `config.json` is `KeplerEncoderConfig.to_dict()`; `from_dict` refuses unknown versions and
unknown fields rather than guessing. Paper defaults (Experiments, "Training results"): d=256, M=8
queries, L=2 blocks, 8 heads, over 196 vision + 8 motor + 13 ee tokens.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lerobot_kepler._lazy import lazy_exports
from lerobot_kepler.spec.features import EE_WINDOW_ROWS
from lerobot_kepler.spec.packet import EE_CHANNELS
from lerobot_kepler.spec.robots import MOTOR_CHANNELS, MOTOR_ROWS

CONFIG_VERSION = 1
CONFIG_NAME = "config.json"
MODEL_TYPE = "kepler_encoder"


# int fields that are not sizes or counts (every other int field must be >= 1).
NON_COUNT_FIELDS = ("backbone_seed", "scene_dim")
# The training data's description (optional; kepler-train fills it): see the fields' comment.
TRAINED_ON = ("trained_datasets", "trained_camera_keys", "trained_frame_sizes", "trained_robot_types")


def _matches(value, hint) -> bool:
    """Whether `value` is of the annotated type `hint` (classes, `X | None`, dict[...] / list[...])."""
    if hint is Any:
        return True
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return any(_matches(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    origin = typing.get_origin(hint) or hint
    if origin is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if origin is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, origin)


def check_field_types(obj) -> None:
    """TypeError naming every field of dataclass `obj` whose value does not match its annotation."""
    hints = typing.get_type_hints(type(obj))
    bad = [f"{f.name} must be {_type_name(hints[f.name])}, got {type(getattr(obj, f.name)).__name__} {getattr(obj, f.name)!r}"
           for f in dataclasses.fields(obj) if not _matches(getattr(obj, f.name), hints[f.name])]
    if bad:
        raise TypeError(f"{type(obj).__name__}: " + "; ".join(bad))


def _type_name(hint) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _int_fields(obj):
    hints = typing.get_type_hints(type(obj))
    return [(f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj) if int in (hints[f.name], *typing.get_args(hints[f.name]))]


@dataclass
class KeplerEncoderConfig:
    # Frozen vision backbone (timm). `backbone_weights`: None = random init seeded by `backbone_seed`,
    # else a hub repo id or a local .safetensors file / folder holding model.safetensors.
    backbone: str = "vit_base_patch16_224"
    backbone_kwargs: dict = field(default_factory=dict)  # timm.create_model overrides (depth, embed_dim, ...)
    backbone_weights: str | None = None
    backbone_seed: int = 0
    # "auto": bf16 weights and activations where bf16 matmul is native (CPU AMX / AVX512-BF16, CUDA cc >= 8.0),
    # else fp32; "bf16" / "fp32" force one; "int8" (opt-in, CPU) runs the blocks' linears as dynamic int8.
    # Tokens leave the backbone as fp32 (backbone.resolve_backbone_precision).
    backbone_precision: str = "auto"
    # Opt-in torch.compile of the backbone (inductor, weights frozen in): faster per frame after a compile of
    # about a minute per input shape on CPU (bench/encoder.py measures both).
    backbone_compile: bool = False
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
    # Scene tokens (the masked modality "s", spec/latents.py): the width S of the scene vector, one token per
    # entry; 0 = no scene (the default: such an encoder computes what it did before the scene existed).
    scene_dim: int = 0
    # What the encoder was trained on, recorded by kepler-train from its datasets (TRAINED_ON): the datasets'
    # names (their folder names; the model card's `datasets`), the camera (video feature) keys its frames came
    # from, their frame sizes [H, W], the robot types. None: not recorded (checkpoints made before these
    # fields, encoders built by hand). They change no weight; kepler-encode-dataset compares a dataset with the
    # camera, frame-size and robot fields.
    trained_datasets: list[str] | None = None
    trained_camera_keys: list[str] | None = None
    trained_frame_sizes: list[list[int]] | None = None
    trained_robot_types: list[str] | None = None
    config_version: int = CONFIG_VERSION

    def __post_init__(self):
        check_field_types(self)
        bad = [f"{name}={getattr(self, name)}" for name, value in _int_fields(self)
               if name not in NON_COUNT_FIELDS and value is not None and value < 1]
        if bad:
            raise ValueError(f"KeplerEncoderConfig: sizes and counts must be >= 1, got {', '.join(bad)}")
        if self.scene_dim < 0:
            raise ValueError(f"KeplerEncoderConfig: scene_dim must be >= 0 (0 = no scene), got {self.scene_dim}")
        if self.dim % self.heads:
            raise ValueError(f"KeplerEncoderConfig: dim={self.dim} must be divisible by heads={self.heads}")
        for name in ("trained_datasets", "trained_camera_keys", "trained_robot_types"):
            value = getattr(self, name)
            if value is not None and not all(isinstance(v, str) and v for v in value):
                raise ValueError(f"KeplerEncoderConfig: {name} must be a list of names, got {value!r}")
        sizes = self.trained_frame_sizes
        if sizes is not None and not all(isinstance(hw, list) and len(hw) == 2 and all(_matches(v, int) and v >= 1 for v in hw)
                                         for hw in sizes):
            raise ValueError(f"KeplerEncoderConfig: trained_frame_sizes must be a list of [H, W] pixel sizes, got {sizes!r}")

    @classmethod
    def tiny(cls, **overrides) -> KeplerEncoderConfig:
        """A small randomly initialised ViT (196 tokens of width 192, 2 blocks) and d=64: tests and the demo."""
        base = dict(backbone="vit_tiny_patch16_224", backbone_kwargs={"depth": 2}, dim=64, heads=8)
        return cls(**{**base, **overrides})

    def to_dict(self) -> dict:
        # An unrecorded TRAINED_ON field is left out: such a config.json reads as before these fields existed,
        # by this version and by older ones, which refuse unknown fields.
        data = dataclasses.asdict(self)
        return {"model_type": MODEL_TYPE, **{k: v for k, v in data.items() if not (k in TRAINED_ON and v is None)}}

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> KeplerEncoderConfig:
        data = dict(data)
        if data.pop("model_type", MODEL_TYPE) != MODEL_TYPE:
            raise ValueError(f"{source}: not a Kepler encoder config (model_type={data.get('model_type')!r})")
        version = data.get("config_version")
        if version != CONFIG_VERSION:
            raise ValueError(f"{source}: unknown config_version {version!r}; this lerobot-kepler reads {CONFIG_VERSION}")
        known = {f.name for f in dataclasses.fields(cls)}
        if unknown := sorted(set(data) - known):
            raise ValueError(f"{source}: unknown config fields {unknown}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: {err}") from err

    def save(self, directory: str | Path) -> Path:
        path = Path(directory) / CONFIG_NAME
        path.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")
        return path

    @classmethod
    def load(cls, directory: str | Path) -> KeplerEncoderConfig:
        path = Path(directory) / CONFIG_NAME
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: cannot read encoder config ({err})") from err
        return cls.from_dict(data, source=str(path))


# KeplerConfig: this class's name before 0.1.1, which read as the policy's (lerobot_policy_kepler.KeplerConfig);
# checkpoints are unaffected by the rename (config.json records no class name).
__getattr__, __dir__ = lazy_exports(__name__, {}, deprecated={"KeplerConfig": ("lerobot_kepler", "KeplerEncoderConfig")})
