"""LeRobot env plugin "kepler_metaworld": MetaWorld with every stream of the Kepler data contract.

LeRobot's CLIs (`lerobot-eval`, `lerobot-train`, ...) import this package by its distribution name
(`lerobot_env_*`), so `--env.type=kepler_metaworld` needs no `--env.discover_packages_path`; Python
users import it themselves before `make_env_config("kepler_metaworld", ...)`. Importing it registers
three names and loads no simulator (the env module imports MetaWorld when an env is made):
- the env type `kepler_metaworld` (`configuration_kepler_metaworld.py`; the env is `kepler_metaworld.py`);
- the processor step `kepler_latent_tap` (`latent_tap.py`);
- the processor step `kepler_latent` (lerobot_kepler.latent_step), so a checkpoint's saved
  preprocessor that holds it deserialises in `lerobot-eval`.
"""

import lerobot_kepler.latent_step  # noqa: F401  (registers `kepler_latent`)

from .configuration_kepler_metaworld import KeplerMetaworldEnvConfig
from .constants import ENV_TYPE
from .latent_tap import LatentTapProcessorStep, read_tap

__all__ = ["ENV_TYPE", "KeplerMetaworldEnvConfig", "LatentTapProcessorStep", "read_tap"]
