"""Policy config `KeplerConfig`, registered as LeRobot policy type "kepler".

The encoder's own config is `lerobot_kepler.KeplerEncoderConfig`. LeRobot's factory needs this class to be
`<Name>Config` next to `modeling_kepler.<Name>Policy`, so the policy config keeps the name `KeplerConfig`
(-> `KeplerPolicy`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from draccus.utils import ParsingError
from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_kepler.spec.features import IMAGE, KEPLER_TOKENS
from lerobot_kepler.model.hub import local_or_hub

HEADS = ("mlp", "tokens")


@PreTrainedConfig.register_subclass("kepler")
@dataclass
class KeplerConfig(PreTrainedConfig):
    """An action head on the frozen Kepler encoder (plus, optionally, `observation.state`).

    `head="mlp"` reads the pooled vision latent z_v [B, d]; `head="tokens"` is a small transformer decoder
    whose `chunk_size` learned action queries attend to the M Kepler tokens [B, M, d] (and a state token).

    Args:
        encoder_path: local folder or hub repo id of a Kepler encoder (`KeplerEncoder.save_pretrained`).
            Read once, when a policy is created from scratch; a saved policy carries the encoder weights.
        encoder_revision: hub revision of `encoder_path`.
        encoder_config: the encoder's `KeplerConfig.to_dict()`, recorded on creation so a checkpoint
            rebuilds the encoder skeleton without touching `encoder_path`. Leave it unset.
        camera_key: the camera whose frames give z_v (or the tokens, computed live).
        tokens_key: the column of precomputed Kepler tokens [M, d] (`kepler-encode-dataset --tokens`). With
            head="tokens" and this column in the dataset the policy reads it instead of the camera (no encoder
            pass in training).
        use_state: also feed the (normalised) `observation.state` to the head.
        chunk_size: actions predicted per call; n_action_steps of them are executed.
        head: "mlp" (on z_v) or "tokens" (a transformer decoder on the Kepler tokens).
        hidden_dim, num_hidden_layers: the MLP head.
        dim_model, n_heads, n_decoder_layers, dim_feedforward: the token head (ACT's names).
        dropout: both heads.
    """

    encoder_path: str | None = None
    encoder_revision: str | None = None
    encoder_config: dict[str, Any] | None = None
    camera_key: str = IMAGE
    tokens_key: str = KEPLER_TOKENS
    use_state: bool = True

    n_obs_steps: int = 1
    chunk_size: int = 8
    n_action_steps: int = 8

    head: str = "mlp"
    hidden_dim: int = 256
    num_hidden_layers: int = 2
    # Token head: sized for a 2-core CPU (0.14 M weights at M=8, d=64); ACT's own is 512 wide.
    dim_model: int = 64
    n_heads: int = 4
    n_decoder_layers: int = 2
    dim_feedforward: int = 256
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
        # ParsingError, not ValueError: the CLI's parser (draccus) replaces a ValueError's message by "Couldn't
        # instantiate class KeplerConfig", and prints this one.
        if self.head not in HEADS:
            raise ParsingError(f"kepler policy: --policy.head={self.head!r} is not one of {', '.join(HEADS)}")
        if self.head == "tokens" and self.dim_model % self.n_heads:
            raise ParsingError(f"kepler policy: --policy.dim_model={self.dim_model} is not a multiple of --policy.n_heads={self.n_heads}")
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
        """Keeps only the inputs the head reads (the camera or the token column, and the state if used), so
        the normaliser and eval-time checks do not ask for the dataset's other observation streams."""
        inputs = self.input_features or {}
        if self.head == "tokens" and self.tokens_key in inputs:
            vision = self.tokens_key
            tokens = inputs[vision]
            if len(tokens.shape) != 2:
                raise ValueError(f"kepler policy: {vision!r} must be [M, d] Kepler tokens, got shape {tuple(tokens.shape)}")
            # LeRobot types every non-camera observation.* column STATE, which this config normalises mean/std
            # (with the dataset's stats of an [M, d] column: one mean and std per channel, over frames and
            # tokens). The tokens must pass unnormalised: the live path (encode_tokens of the camera, inside
            # the policy, after the normaliser) gets raw tokens, so a normalised column would train the head on
            # other numbers than a camera-fed evaluation gives it, and the head's LayerNorm sets each token's
            # scale anyway. ENV is not in normalization_mapping, so the normaliser leaves it alone whatever stats
            # lerobot-train hands it (fresh, resumed or fine-tuned).
            inputs = {**inputs, vision: PolicyFeature(type=FeatureType.ENV, shape=tuple(tokens.shape))}
        else:
            vision = self.camera_key
            camera = inputs.get(vision)
            if camera is None or camera.type is not FeatureType.VISUAL:
                column = f" and no {self.tokens_key!r} column" if self.head == "tokens" else ""
                raise ValueError(
                    f"kepler policy: camera_key {self.camera_key!r} is not a visual input{column}; "
                    f"visual inputs: {sorted(k for k, f in inputs.items() if f.type is FeatureType.VISUAL)}"
                )
        if self.use_state and OBS_STATE not in inputs:
            raise ValueError(f"kepler policy: use_state=True but there is no {OBS_STATE!r} input")
        if not self.output_features or ACTION not in self.output_features:
            raise ValueError(f"kepler policy: no {ACTION!r} output feature")
        keep = [vision] + ([OBS_STATE] if self.use_state else [])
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
