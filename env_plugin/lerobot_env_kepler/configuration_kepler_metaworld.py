"""`--env.type=kepler_metaworld`: the config LeRobot's CLIs parse, registered on import of this plugin.

Kept apart from the env (`kepler_metaworld.py`) as LeRobot keeps `envs/configs.py` apart from
`envs/metaworld.py`: LeRobot's CLIs import every installed `lerobot_env_*` distribution on start, so
registering the type must not import MetaWorld or MuJoCo; `create_envs` imports the env when an
evaluation asks for one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from lerobot_env_kepler.constants import CAMERA, DEFAULT_MAX_STEPS, DEFAULT_SIZE, ENV_TYPE, FPS
from lerobot_kepler.spec import features as kf


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class KeplerMetaworldEnvConfig(EnvConfig):
    """`--env.type=kepler_metaworld`: one MT1 task (`--env.task=reach-v3`) with the Kepler streams."""

    task: str = "reach-v3"
    fps: int = FPS
    episode_length: int = DEFAULT_MAX_STEPS
    size: int = DEFAULT_SIZE  # square observation frames
    fast_render: bool = True
    episode_log: str | None = None  # append the env's own reset / is_success events here (.jsonl)
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        self.features = {
            "action": PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
            f"pixels/{CAMERA}": PolicyFeature(type=FeatureType.VISUAL, shape=(self.size, self.size, 3)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(kf.STATE_DIM,)),
        }
        self.features_map = {"action": kf.ACTION, f"pixels/{CAMERA}": kf.IMAGE, "agent_pos": kf.STATE}

    @property
    def gym_kwargs(self) -> dict:
        return {"size": self.size, "fast_render": self.fast_render, "max_episode_steps": self.episode_length,
                "fps": self.fps, "episode_log": self.episode_log}

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        import gymnasium as gym

        from lerobot_env_kepler.kepler_metaworld import KeplerMetaworldEnv, canonical_task

        task = canonical_task(self.task)
        kwargs = self.gym_kwargs
        env_cls = gym.vector.AsyncVectorEnv if (use_async_envs and n_envs > 1) else gym.vector.SyncVectorEnv
        fns = [lambda: KeplerMetaworldEnv(task, **kwargs) for _ in range(n_envs)]
        return {ENV_TYPE: {0: env_cls(fns)}}
