"""lerobot-kepler: the Kepler multimodal robot encoder as a LeRobot plugin.

`KeplerEncoderConfig` and `KeplerEncoder` are imported lazily, so that light modules (robot schemas, feature
names, encodings) load without importing timm.
"""

__all__ = ["KeplerEncoderConfig", "KeplerEncoder"]
__version__ = "0.1.0"


def __getattr__(name: str):
    if name == "KeplerEncoderConfig":
        from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

        return KeplerEncoderConfig
    if name == "KeplerConfig":  # deprecated alias (0.1.x), removed in the next release
        from lerobot_kepler.model import configuration_kepler

        return configuration_kepler.KeplerConfig  # warns there
    if name == "KeplerEncoder":
        from lerobot_kepler.model.modeling_kepler import KeplerEncoder

        return KeplerEncoder
    raise AttributeError(f"module 'lerobot_kepler' has no attribute {name!r}")
