"""The `kepler_metaworld` env's fixed facts, one place each, shared by its config, the env and the recorder.

A module of its own so that the config (imported by every LeRobot CLI on start) reads them without
importing the env module, which imports MetaWorld and MuJoCo.
"""

ENV_TYPE = "kepler_metaworld"
CAMERA = "primary"  # obs["pixels"]["primary"] -> observation.images.primary (kf.IMAGE)
FPS = 80  # LeRobot's MetaWorld env: frame_skip 5 x 2.5 ms
DEFAULT_SIZE = 128  # square observation frames
DEFAULT_MAX_STEPS = 500  # MT1's max_path_length
