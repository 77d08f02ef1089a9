"""`kepler_latent_tap`: a processor step that appends one observation key's value to a .jsonl file.

Inserted right after the `kepler_latent` step of a checkpoint's saved preprocessor, it records the
latent the policy actually received during `lerobot-eval`, so a test can compare it with the dataset
column `kepler-encode-dataset` wrote for the same frame. It changes nothing in the observation.
Registered on import of `lerobot_env_kepler`, which LeRobot's CLIs load by its distribution name.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

REGISTRY_NAME = "kepler_latent_tap"


@ProcessorStepRegistry.register(name=REGISTRY_NAME)
@dataclass
class LatentTapProcessorStep(ObservationProcessorStep):
    key: str = "observation.environment_state"
    path: str = ""

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        value = torch.as_tensor(observation[self.key]).detach().to("cpu", torch.float64)
        with Path(self.path).open("a") as f:
            f.write(json.dumps(value.reshape(-1, value.shape[-1]).tolist()) + "\n")
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"key": self.key, "path": self.path}

    def transform_features(self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]):
        return features


def read_tap(path: Path) -> list[list[list[float]]]:
    """One entry per preprocessor call: [batch][dim]."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
