"""`kepler_latent`: a LeRobot processor step that adds a camera's frozen vision latent z_v as a feature.

Put it in any policy's preprocessor, or run it over LeRobot dataset batches or robot observations:

    step = KeplerLatentProcessorStep(encoder_path="org/kepler-encoder")  # or a local folder
    preprocessor.steps.insert(index_of("normalizer_processor"), step)

It must run *before* the normalizer: the encoder normalises pixels itself (ImageNet mean/std) and
expects raw frames (uint8 0..255 or float 0..1). z_v is `KeplerEncoder.encode_images`: the fused
latent with the motor and end-effector tokens hidden (eqs. (6)-(7) with hide={"m", "e"}).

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

from lerobot_kepler.features import IMAGE

KEPLER_LATENT = "observation.kepler_latent"
REGISTRY_NAME = "kepler_latent"


@ProcessorStepRegistry.register(name=REGISTRY_NAME)
@dataclass
class KeplerLatentProcessorStep(ObservationProcessorStep):
    """observation[camera_key] ([B, 3, H, W] or [3, H, W] tensor; [B, H, W, 3] / [H, W, 3] numpy from a
    robot) -> observation[output_key] = z_v ([B, d] or [d], float32, on the image's device).

    Args:
        encoder_path: a local folder written by `KeplerEncoder.save_pretrained`, or a hub repo id.
        revision: hub revision (branch, tag or commit) when `encoder_path` is a repo id.
        camera_key: the observation key of the camera frames.
        output_key: where z_v goes; an `observation.*` key so LeRobot treats it as a state input.
        device: where the encoder runs ("cpu", "cuda", ...).
    """

    encoder_path: str = ""
    revision: str | None = None
    camera_key: str = IMAGE
    output_key: str = KEPLER_LATENT
    device: str = "cpu"
    _encoder: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self):
        if not self.encoder_path:
            raise ValueError("kepler_latent: `encoder_path` (local encoder folder or hub repo id) is required")

    @property
    def encoder(self):
        """The frozen `KeplerEncoder`, loaded on first access."""
        if self._encoder is None:
            from lerobot_kepler.modeling_kepler import KeplerEncoder  # lazy: keeps pipeline deserialisation light

            encoder = KeplerEncoder.from_pretrained(self.encoder_path, revision=self.revision)
            self._encoder = encoder.to(self.device).eval().requires_grad_(False)
        return self._encoder

    @property
    def latent_dim(self) -> int:
        return self.encoder.config.dim

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if self.camera_key not in observation:
            raise KeyError(
                f"kepler_latent: camera key {self.camera_key!r} not in the observation (keys: {sorted(observation)})"
            )
        images, unbatched = _as_channels_first_batch(observation[self.camera_key], self.camera_key)
        with torch.no_grad():
            z_v = self.encoder.encode_images(images.to(self.device)).float()
        z_v = z_v.to(images.device)
        observation[self.output_key] = z_v[0] if unbatched else z_v
        return observation

    def get_config(self) -> dict[str, Any]:
        return {
            "encoder_path": self.encoder_path,
            "revision": self.revision,
            "camera_key": self.camera_key,
            "output_key": self.output_key,
            "device": self.device,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """Adds `output_key` as a STATE feature of shape (d,); the camera feature stays."""
        observation = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        observation[self.output_key] = PolicyFeature(type=FeatureType.STATE, shape=(self.latent_dim,))
        return {**features, PipelineFeatureType.OBSERVATION: observation}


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
