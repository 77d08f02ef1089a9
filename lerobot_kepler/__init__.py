"""lerobot-kepler: the Kepler multimodal robot encoder as a LeRobot plugin."""

from lerobot_kepler.configuration_kepler import KeplerConfig
from lerobot_kepler.modeling_kepler import KeplerEncoder

__all__ = ["KeplerConfig", "KeplerEncoder"]
__version__ = "0.1.0"
