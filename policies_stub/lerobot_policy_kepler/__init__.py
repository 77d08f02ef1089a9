"""LeRobot policy plugin "kepler": an action head on the frozen Kepler vision latent z_v.

LeRobot's CLIs import this package by its distribution name (`lerobot_policy_*`), which registers the
policy type; Python users import it themselves before `make_policy(...)`.
"""

from .configuration_kepler import KeplerConfig
from .modeling_kepler import KeplerPolicy
from .processor_kepler import make_kepler_pre_post_processors

__all__ = ["KeplerConfig", "KeplerPolicy", "make_kepler_pre_post_processors"]
