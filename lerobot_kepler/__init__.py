"""lerobot-kepler: the Kepler multimodal robot encoder as a LeRobot plugin.

`KeplerConfig` and `KeplerEncoder` are imported lazily, so that light modules (robot schemas, feature
names, encodings) load without importing timm.
"""

__all__ = ["KeplerConfig", "KeplerEncoder"]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name == "KeplerConfig":
        from lerobot_kepler.configuration_kepler import KeplerConfig

        return KeplerConfig
    if name == "KeplerEncoder":
        from lerobot_kepler.modeling_kepler import KeplerEncoder

        return KeplerEncoder
    raise AttributeError(f"module 'lerobot_kepler' has no attribute {name!r}")
