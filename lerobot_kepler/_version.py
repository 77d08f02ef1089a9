"""`__version__`: the installed distribution's version, so that pyproject.toml's `version` is the one string.

A module of its own because importlib.metadata costs about 0.1 s to import: `lerobot_kepler.__version__`
loads it on first read (`_lazy.lazy_exports`), and importing the package (every CLI does) stays light.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lerobot-kepler")
except PackageNotFoundError:  # a source tree on sys.path, never installed (LeRobot answers the same)
    __version__ = "unknown"
