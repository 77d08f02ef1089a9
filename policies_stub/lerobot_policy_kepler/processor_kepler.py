"""Pre/post-processors of the kepler policy: LeRobot's default pipeline pair.

Preprocessor: rename_observations_processor -> to_batch_processor -> device_processor ->
normalizer_processor; postprocessor: unnormalizer_processor -> device_processor. The default step
names matter: lerobot-train and lerobot-eval pass overrides keyed by them. Frames pass the
normaliser untouched (VISUAL is IDENTITY): the frozen encoder inside the policy normalises them.
"""

from __future__ import annotations

from typing import Any

import torch

from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from .configuration_kepler import KeplerConfig


def make_kepler_pre_post_processors(
    config: KeplerConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
