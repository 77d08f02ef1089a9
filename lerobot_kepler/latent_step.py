"""`kepler_latent`: a LeRobot processor step that adds a frozen Kepler latent of each frame as a feature.

Put it in any policy's preprocessor, or run it over LeRobot dataset batches or robot observations:

    step = KeplerLatentProcessorStep(encoder_path="org/kepler-encoder")  # or a local folder
    preprocessor.steps.insert(index_of("normalizer_processor"), step)

With `output_key="observation.environment_state"` it feeds LeRobot's built-in ACT and Diffusion policies
at run time the same vector `kepler-encode-dataset` stored in their training dataset; with
`tokens_key="observation.kepler_tokens"` (and `patch_grid=k`) also the tokens `--tokens` (`--patch-grid k`)
stored (`exports_of` is the one computation both use).

It must run *before* the normalizer: the encoder normalises pixels itself (ImageNet mean/std) and
expects raw frames (uint8 0..255 or float 0..1), and the state streams in their dataset units.
`latent` picks a latent of eq. (8) by the modalities it hides (`EXPORTED`): z_v (default,
`KeplerEncoder.encode_images`: motor and end-effector tokens hidden), z (nothing hidden) or z_state
(vision hidden). z and z_state read the state streams through the packet rules of the robot's schema.

The encoder is loaded lazily on first use, so building or deserialising a pipeline costs nothing
until data flows. The step stores no tensors of its own (`state_dict` is empty): the weights are
named by `encoder_path` (+ `revision`), which is what `get_config` saves.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.features import IMAGE
from lerobot_kepler.spec.latents import EXPORTED
from lerobot_kepler.spec.packet import build_packet
from lerobot_kepler.spec.robots import RobotSchema, get_robot

KEPLER_LATENT = "observation.kepler_latent"
REGISTRY_NAME = "kepler_latent"


def needs_camera(latent: str) -> bool:
    return "v" not in EXPORTED[latent]


def required_streams(robot: RobotSchema) -> list[str]:
    """Features z and z_state need from a frame of this robot: observation.state always, joint velocities
    and the F/T window only where the schema says the robot has them (they are masked out otherwise)."""
    needed = [kf.STATE]
    if robot.joint_velocity:
        needed.append(kf.JOINT_VELOCITY)
    if robot.force_sensor:
        needed += [kf.EE_WINDOW, kf.EE_WINDOW_MASK]
    return needed


def state_streams(observation: dict, robot: RobotSchema) -> dict[str, torch.Tensor]:
    """The build_packet input from a frame of any LeRobot dataset ([B, ...] arrays or tensors): the streams
    of `required_streams`, plus zeros for the rest (masked invalid by the schema; the timestamp is unused)."""
    missing = [k for k in required_streams(robot) if k not in observation]
    if missing:
        raise KeyError(f"kepler_latent: robot {robot.name!r} needs {missing} for the state streams (keys: {sorted(observation)})")
    state = torch.as_tensor(observation[kf.STATE], dtype=torch.float32)
    if state.shape[-1] != kf.STATE_DIM:
        raise ValueError(f"kepler_latent: {kf.STATE} must be [..., {kf.STATE_DIM}] (q1..q7, gripper width m), got {tuple(state.shape)}")
    batch = state.shape[:-1]
    streams = {kf.STATE: state}
    for key, shape in kf.PACKET_STREAM_SHAPES.items():
        value = observation.get(key)
        streams[key] = torch.zeros(*batch, *shape, device=state.device) if value is None else torch.as_tensor(value, device=state.device)
    return streams


def latent_of(encoder, latent: str, images: torch.Tensor | None = None, observation: dict | None = None,
              robot: RobotSchema | None = None) -> torch.Tensor:
    """One latent of eq. (8), [B, d]: images [B, 3, H, W] (uint8 or float in [0, 1]) for z_v and z;
    `observation` ([B, ...] state streams, see `state_streams`) and `robot` for z and z_state."""
    if latent == "z_v":
        return encoder.encode_images(images)
    packet = build_packet(state_streams(observation, robot), robot)
    if latent == "z":
        packet["rgb"] = images
    else:
        # z_state hides v, so its attention weights on vision tokens are exactly zero: an empty vision
        # token set gives the same latent without decoding a frame.
        packet["vision_tokens"] = torch.zeros(len(packet["ts"]), 0, encoder.config.vision_dim, device=encoder.device)
    return encoder.encode(packet, hide=EXPORTED[latent])


def exports_of(encoder, latent: str, images: torch.Tensor | None = None, observation: dict | None = None,
               robot: RobotSchema | None = None, tokens: bool = False, patch_grid: int | None = None
               ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """`latent_of`'s latent [B, d] and the token export of the same frames, keyed by their data contract names:
    with `tokens`, KEPLER_TOKENS [B, M, d] (`KeplerEncoder.encode_tokens`); with `patch_grid=k`,
    KEPLER_PATCH_GRID [B, k*k, D_v]. For z_v one vision pass serves both: z_v is the tokens' mean over M
    (eq. (7)), the same bits as `encode_images` (z and z_state take their own pass).
    `kepler-encode-dataset` and the `kepler_latent` step both call this."""
    if not tokens and not patch_grid:
        return latent_of(encoder, latent, images, observation, robot), {}
    out = encoder.encode_tokens(images, patch_grid=patch_grid)
    queries, grid = out if patch_grid else (out, None)
    z = queries.mean(1) if latent == "z_v" else latent_of(encoder, latent, images, observation, robot)
    exported = {kf.KEPLER_TOKENS: queries} if tokens else {}
    return z, exported | ({kf.KEPLER_PATCH_GRID: grid} if patch_grid else {})


def export_features(config, tokens: bool = False, patch_grid: int | None = None) -> dict[str, dict]:
    """The feature spec (`token_features`) of what `exports_of` returns besides the latent, for an encoder of
    `config`: tokens [M, d], patch grid [k*k, D_v]."""
    return kf.token_features(tokens=(config.num_queries, config.dim) if tokens else None,
                             patch_grid=(patch_grid, config.vision_dim) if patch_grid else None)


@ProcessorStepRegistry.register(name=REGISTRY_NAME)
@dataclass
class KeplerLatentProcessorStep(ObservationProcessorStep):
    """observation[camera_key] ([B, 3, H, W] or [3, H, W] tensor; [B, H, W, 3] / [H, W, 3] numpy from a
    robot) and, for z / z_state, the state streams -> observation[output_key] = the latent ([B, d] or [d],
    float32, on the input's device).

    Args:
        encoder_path: a local folder written by `KeplerEncoder.save_pretrained`, or a hub repo id.
        revision: hub revision (branch, tag or commit) when `encoder_path` is a repo id.
        camera_key: the observation key of the camera frames.
        output_key: where the latent goes; an `observation.*` key so LeRobot treats it as a state input
            (`observation.environment_state` for ACT and Diffusion).
        latent: "z_v" (vision only), "z" (all modalities) or "z_state" (vision hidden), see `EXPORTED`.
        robot_type: the robot schema z and z_state read the state streams with (`lerobot_kepler.spec.robots`).
        device: where the encoder runs ("cpu", "cuda", ...).
        tokens_key: also write the frame's Kepler tokens ([B, M, d] or [M, d], the M query outputs that z_v
            pools) under this key, e.g. `observation.kepler_tokens` (`KEPLER_TOKENS`, the dataset column's name).
        patch_grid: also write the backbone's patch grid pooled to k x k ([B, k*k, D_v]) under `patch_grid_key`.
    Tokens and patch grid are of the vision-only pass whatever `latent` is, so they need the camera.
    """

    encoder_path: str = ""
    revision: str | None = None
    camera_key: str = IMAGE
    output_key: str = KEPLER_LATENT
    latent: str = "z_v"
    robot_type: str | None = None
    device: str = "cpu"
    tokens_key: str | None = None
    patch_grid: int | None = None
    patch_grid_key: str = kf.KEPLER_PATCH_GRID
    _encoder: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        if not self.encoder_path:
            raise ValueError("kepler_latent: `encoder_path` (local encoder folder or hub repo id) is required")
        if self.latent not in EXPORTED:
            raise ValueError(f"kepler_latent: latent={self.latent!r}; choose one of {sorted(EXPORTED)}")
        if self.latent != "z_v" and not self.robot_type:
            raise ValueError(f"kepler_latent: latent={self.latent!r} reads the state streams and needs `robot_type`")
        if self.latent != "z_v":
            get_robot(self.robot_type)  # an unknown robot_type fails here, naming the known ones
        if self.patch_grid is not None and (isinstance(self.patch_grid, bool) or not isinstance(self.patch_grid, int)
                                            or self.patch_grid < 1):
            raise ValueError(f"kepler_latent: patch_grid={self.patch_grid!r}; must be an integer >= 1 (or None)")
        written = [self.output_key, self.tokens_key, self.patch_grid_key if self.patch_grid else None]
        written = [key for key in written if key is not None]
        if len(set(written)) < len(written):
            raise ValueError(f"kepler_latent: output_key, tokens_key and patch_grid_key must differ, got {written}")

    @property
    def robot(self) -> RobotSchema | None:
        return get_robot(self.robot_type) if self.latent != "z_v" else None

    @property
    def encoder(self):
        """The frozen `KeplerEncoder`, loaded on first access."""
        if self._encoder is None:
            from lerobot_kepler.model.modeling_kepler import KeplerEncoder  # lazy: keeps pipeline deserialisation light

            encoder = KeplerEncoder.from_pretrained(self.encoder_path, revision=self.revision)
            self._encoder = encoder.to(self.device).eval().requires_grad_(False)
        return self._encoder

    @property
    def latent_dim(self) -> int:
        return self.encoder.config.dim

    @property
    def _export_keys(self) -> dict[str, str | None]:
        """Where each column of the token export goes: data contract name -> this step's key."""
        return {kf.KEPLER_TOKENS: self.tokens_key, kf.KEPLER_PATCH_GRID: self.patch_grid_key}

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        images, streams = None, None
        if needs_camera(self.latent) or self.tokens_key or self.patch_grid:
            if self.camera_key not in observation:
                raise KeyError(
                    f"kepler_latent: camera key {self.camera_key!r} not in the observation (keys: {sorted(observation)})"
                )
            images, unbatched = _as_channels_first_batch(observation[self.camera_key], self.camera_key)
            images, like = images.to(self.device), images
        if self.latent != "z_v":
            streams, unbatched = _batched_streams(observation)
            like = streams[kf.STATE]
        with torch.no_grad():
            z, exported = exports_of(self.encoder, self.latent, images, streams, self.robot,
                                     tokens=self.tokens_key is not None, patch_grid=self.patch_grid)
        for key, value in [(self.output_key, z), *((self._export_keys[name], v) for name, v in exported.items())]:
            value = value.float().to(like.device)
            observation[key] = value[0] if unbatched else value
        return observation

    def get_config(self) -> dict[str, Any]:
        return {
            "encoder_path": self.encoder_path,
            "revision": self.revision,
            "camera_key": self.camera_key,
            "output_key": self.output_key,
            "latent": self.latent,
            "robot_type": self.robot_type,
            "device": self.device,
            "tokens_key": self.tokens_key,
            "patch_grid": self.patch_grid,
            "patch_grid_key": self.patch_grid_key,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """Adds `output_key` as a STATE feature of shape (d,), and `tokens_key` (M, d) and `patch_grid_key`
        (k*k, D_v) where asked for, with the dataset columns' shapes (`export_features`); the camera feature stays."""
        observation = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        observation[self.output_key] = PolicyFeature(type=FeatureType.STATE, shape=(self.latent_dim,))
        for name, spec in export_features(self.encoder.config, self.tokens_key is not None, self.patch_grid).items():
            observation[self._export_keys[name]] = PolicyFeature(type=FeatureType.STATE, shape=tuple(spec["shape"]))
        return {**features, PipelineFeatureType.OBSERVATION: observation}


def _batched_streams(observation: dict) -> tuple[dict, bool]:
    """The state streams present in `observation` as tensors with a batch axis, and whether one was added."""
    if kf.STATE not in observation:
        raise KeyError(f"kepler_latent: {kf.STATE} not in the observation (keys: {sorted(observation)})")
    unbatched = np.ndim(observation[kf.STATE]) == 1
    keys = [kf.STATE, *kf.PACKET_STREAM_SHAPES]
    streams = {k: torch.as_tensor(observation[k]) for k in keys if k in observation}
    return ({k: v[None] for k, v in streams.items()} if unbatched else streams), unbatched


def _as_channels_first_batch(image, key: str) -> tuple[torch.Tensor, bool]:
    """LeRobot convention: tensors are channels-first ([B,] 3, H, W); numpy frames from robots are
    channels-last ([B,] H, W, 3). Returns ([B, 3, H, W] tensor, whether a batch axis was added)."""
    if isinstance(image, np.ndarray):
        if image.ndim not in (3, 4) or image.shape[-1] != 3:
            raise ValueError(f"kepler_latent: {key}: numpy frames must be [H, W, 3] or [B, H, W, 3], got {image.shape}")
        image = torch.from_numpy(np.ascontiguousarray(image)).movedim(-1, -3)
    if not isinstance(image, torch.Tensor):
        raise TypeError(f"kepler_latent: {key}: expected a tensor or numpy array, got {type(image).__name__}")
    if image.ndim not in (3, 4) or image.shape[-3] != 3:
        raise ValueError(f"kepler_latent: {key}: tensors must be [3, H, W] or [B, 3, H, W], got {tuple(image.shape)}")
    unbatched = image.ndim == 3
    return (image[None] if unbatched else image), unbatched
