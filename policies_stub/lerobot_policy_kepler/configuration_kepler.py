"""Policy config `KeplerConfig`, registered as LeRobot policy type "kepler".

The encoder's own config is `lerobot_kepler.KeplerEncoderConfig`. LeRobot's factory needs this class to be
`<Name>Config` next to `modeling_kepler.<Name>Policy`, so the policy config keeps the name `KeplerConfig`
(-> `KeplerPolicy`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_kepler.spec.features import IMAGE
from lerobot_kepler.model.hub import local_or_hub


@PreTrainedConfig.register_subclass("kepler")
@dataclass
class KeplerConfig(PreTrainedConfig):
    """An MLP action head on the frozen Kepler vision latent z_v (plus, optionally, `observation.state`).

    Args:
        encoder_path: local folder or hub repo id of a Kepler encoder (`KeplerEncoder.save_pretrained`).
            Read once, when a policy is created from scratch; a saved policy carries the encoder weights.
        encoder_revision: hub revision of `encoder_path`.
        encoder_config: the encoder's `KeplerConfig.to_dict()`, recorded on creation so a checkpoint
            rebuilds the encoder skeleton without touching `encoder_path`. Leave it unset.
        camera_key: the camera whose frames give z_v.
        use_state: also feed the (normalised) `observation.state` to the head.
        chunk_size: actions predicted per call; n_action_steps of them are executed.
    """

    encoder_path: str | None = None
    encoder_revision: str | None = None
    encoder_config: dict[str, Any] | None = None
    camera_key: str = IMAGE
    use_state: bool = True

    n_obs_steps: int = 1
    chunk_size: int = 8
    n_action_steps: int = 8

    hidden_dim: int = 256
    num_hidden_layers: int = 2
    dropout: float = 0.1

    # The encoder normalises pixels itself (ImageNet statistics), so frames pass through untouched.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4

    def __post_init__(self):
        super().__post_init__()
        if self.n_obs_steps != 1:
            raise ValueError(f"kepler policy: n_obs_steps must be 1, got {self.n_obs_steps}")
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(
                f"kepler policy: need 1 <= n_action_steps ({self.n_action_steps}) <= chunk_size ({self.chunk_size})"
            )
        if self.encoder_path and self.encoder_config is None:  # a mistyped path fails here, before the dataset loads
            local_or_hub(self.encoder_path, "encoder folder (--policy.encoder_path)")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        """Keeps only the inputs the head reads (the camera, and the state if used), so the normaliser
        and eval-time checks do not ask for the dataset's other observation streams."""
        inputs = self.input_features or {}
        camera = inputs.get(self.camera_key)
        if camera is None or camera.type is not FeatureType.VISUAL:
            raise ValueError(
                f"kepler policy: camera_key {self.camera_key!r} is not a visual input; "
                f"visual inputs: {sorted(k for k, f in inputs.items() if f.type is FeatureType.VISUAL)}"
            )
        if self.use_state and OBS_STATE not in inputs:
            raise ValueError(f"kepler policy: use_state=True but there is no {OBS_STATE!r} input")
        if not self.output_features or ACTION not in self.output_features:
            raise ValueError(f"kepler policy: no {ACTION!r} output feature")
        keep = [self.camera_key] + ([OBS_STATE] if self.use_state else [])
        self.input_features = {key: inputs[key] for key in keep}

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
