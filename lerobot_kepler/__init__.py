"""lerobot-kepler: the Kepler multimodal robot encoder as a LeRobot plugin.

`KeplerEncoderConfig`, `KeplerEncoder` and `__version__` are imported lazily (`_lazy.lazy_exports`), so that
light modules (robot schemas, feature names, encodings) load without importing timm.
"""

from lerobot_kepler._lazy import lazy_exports

_EXPORTS = {
    "KeplerEncoderConfig": "lerobot_kepler.model.configuration_kepler",
    "KeplerEncoder": "lerobot_kepler.model.modeling_kepler",
    "__version__": "lerobot_kepler._version",
}
__all__ = ["KeplerEncoderConfig", "KeplerEncoder"]
# KeplerConfig: the encoder config's name before 0.1.1, which read as the policy's (lerobot_policy_kepler.KeplerConfig).
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, deprecated={"KeplerConfig": ("lerobot_kepler", "KeplerEncoderConfig")})
