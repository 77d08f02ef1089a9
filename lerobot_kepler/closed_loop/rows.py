"""The study's rows: which LeRobot policy, on which dataset, reading which observation features.

| row | policy | dataset | reads |
|---|---|---|---|
| act_state | ACT | data_state (no camera; TCP pose as observation.environment_state) | state (8) + TCP pose (7) |
| act_images | ACT, random shift | demos | camera (ResNet-18 from scratch) + observation.state |
| act_images_only | ACT, random shift | demos | camera only |
| act_z_v | ACT | data_z_v (kepler-encode-dataset, cameras dropped) | z_v as observation.environment_state + state |
| kepler_plugin | kepler, head=mlp | demos | the frozen encoder's z_v, computed from the camera + state |
| kepler_tokens | kepler, head=tokens | data_tokens (kepler-encode-dataset --tokens) | Kepler tokens [M, d] + state |
| kepler_tokens_only | kepler, head=tokens, no state | data_tokens | Kepler tokens only |

ACT rows name their inputs (`--policy.input_features`), so no other column of a dataset, such as the
scene state a recorder may add, can reach a baseline. act_images_only keeps observation.state in its
dataset without reading it: LeRobot 0.6.1's ACT takes `batch["observation.state"].device` for the latent
even without a robot-state feature (policies/act/modeling_act.py, the VAE and the zero-latent branches),
so training on a dataset without the column fails with a KeyError; with the feature left out of
input_features the state gets no token and no VAE input, it only names the device.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_kepler.spec import features as kf

ENV_STATE = "observation.environment_state"  # LeRobot's OBS_ENV_STATE, spelled out: --help imports no torch
SCENE_STATE = "observation.scene_state"  # object and goal positions; never a baseline's input


@dataclass(frozen=True)
class Row:
    name: str
    policy_type: str  # lerobot-train --policy.type
    recipe: str  # key of its learning-rate / steps recipe (recipes.json): one per policy type and head
    data: str  # demos | state | z_v | tokens (stages.py builds each)
    inputs: tuple[str, ...] = ()  # ACT: the observation features it reads (--policy.input_features)
    args: tuple[str, ...] = ()  # row-specific lerobot-train options
    augment: bool = False  # random shift of the camera frames (pad 4, random crop; Hansen et al. 2023)
    needs_encoder: bool = False


ROWS = {r.name: r for r in (
    Row("act_state", "act", "act", "state", inputs=(kf.STATE, ENV_STATE)),
    Row("act_images", "act", "act", "demos", inputs=(kf.IMAGE, kf.STATE), augment=True),
    Row("act_images_only", "act", "act", "demos", inputs=(kf.IMAGE,), augment=True),
    Row("act_z_v", "act", "act", "z_v", inputs=(ENV_STATE, kf.STATE), needs_encoder=True),
    Row("kepler_plugin", "kepler", "kepler_mlp", "demos", needs_encoder=True),
    Row("kepler_tokens", "kepler", "kepler_tokens", "tokens", args=("--policy.head=tokens",), needs_encoder=True),
    Row("kepler_tokens_only", "kepler", "kepler_tokens", "tokens", args=("--policy.head=tokens", "--policy.use_state=false"),
        needs_encoder=True),
)}
POLICIES = tuple(ROWS)  # trained by lerobot-train
BASELINES = ("expert", "random")  # run on the same env and seeds, no training
RECIPE_KEYS = tuple(dict.fromkeys(r.recipe for r in ROWS.values()))

