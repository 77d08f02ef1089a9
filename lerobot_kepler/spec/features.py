"""The data contract: feature names, shapes and units of a converted dataset.

Every converter writes these names and every consumer (tokenizer, trainer, probes, policy plugin)
reads them from here. Renaming one is a breaking change of the data contract.
"""

from __future__ import annotations

IMAGE = "observation.images.primary"
STATE = "observation.state"
JOINT_VELOCITY = "observation.joint_velocity"
TCP_POSE = "observation.tcp_pose"
FORCE_TORQUE = "observation.force_torque"
EE_WINDOW = "observation.ee_window"
EE_WINDOW_MASK = "observation.ee_window_mask"
EE_WINDOW_DT_MS = "observation.ee_window_dt_ms"
SOURCE_TIMESTAMP_MS = "observation.source_timestamp_ms"
ACTION = "action"

MAX_JOINTS = 7  # joint rows q1..q7; robots with fewer joints are zero-padded
STATE_DIM = MAX_JOINTS + 1  # q1..q7 + gripper width (m)
EE_WINDOW_ROWS = 13  # high-rate samples kept per camera tick
FT_DIM = 6  # Fx Fy Fz (N), Tx Ty Tz (N·m)
TCP_DIM = 7  # x y z (m), qw qx qy qz
EE_SAMPLE_DIM = FT_DIM + TCP_DIM  # one row of observation.ee_window: zeroed F/T then TCP pose

# Per-frame shapes of the streams `packet.build_packet` reads besides observation.state. A dataset
# that lacks one (no F/T sensor, no joint velocity) feeds zeros: the zero mask marks it invalid,
# exactly as a hardware-absent sensor does (the processor and the monitor both fill them from here).
PACKET_STREAM_SHAPES = {JOINT_VELOCITY: (MAX_JOINTS,), EE_WINDOW: (EE_WINDOW_ROWS, EE_SAMPLE_DIM),
                        EE_WINDOW_MASK: (EE_WINDOW_ROWS,), SOURCE_TIMESTAMP_MS: ()}

JOINT_NAMES = [f"q{i + 1}" for i in range(MAX_JOINTS)]
FT_NAMES = ["fx", "fy", "fz", "tx", "ty", "tz"]
TCP_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz"]


def converted_features(height: int, width: int) -> dict[str, dict]:
    """LeRobotDataset feature spec of a converted dataset (camera frames of `height` x `width`)."""
    return {
        IMAGE: {"dtype": "video", "shape": (height, width, 3), "names": ["height", "width", "channels"]},
        STATE: {"dtype": "float32", "shape": (STATE_DIM,), "names": JOINT_NAMES + ["gripper_width_m"]},
        JOINT_VELOCITY: {"dtype": "float32", "shape": (MAX_JOINTS,), "names": [f"dq{i + 1}" for i in range(MAX_JOINTS)]},
        TCP_POSE: {"dtype": "float32", "shape": (TCP_DIM,), "names": TCP_NAMES},
        FORCE_TORQUE: {"dtype": "float32", "shape": (FT_DIM,), "names": FT_NAMES},
        EE_WINDOW: {"dtype": "float32", "shape": (EE_WINDOW_ROWS, EE_SAMPLE_DIM), "names": None},
        EE_WINDOW_MASK: {"dtype": "float32", "shape": (EE_WINDOW_ROWS,), "names": None},
        EE_WINDOW_DT_MS: {"dtype": "float32", "shape": (EE_WINDOW_ROWS,), "names": None},
        SOURCE_TIMESTAMP_MS: {"dtype": "int64", "shape": (1,), "names": None},
        ACTION: {"dtype": "float32", "shape": (STATE_DIM,), "names": JOINT_NAMES + ["gripper_command_m"]},
    }


# The token export (`KeplerEncoder.encode_tokens`), written by `kepler-encode-dataset --tokens / --patch-grid K`
# and given live by the `kepler_latent` step: z_v is the mean of the tokens over their M rows.
KEPLER_TOKENS = "observation.kepler_tokens"  # float32 [M, d]: the vision-only pass's M query outputs
KEPLER_PATCH_GRID = "observation.kepler_patch_grid"  # float32 [k*k, D_v]: backbone patch tokens pooled to k x k


def token_features(tokens: tuple[int, int] | None = None, patch_grid: tuple[int, int] | None = None) -> dict[str, dict]:
    """LeRobotDataset feature spec of the token columns: tokens=(M, d) declares KEPLER_TOKENS [M, d],
    patch_grid=(k, D_v) declares KEPLER_PATCH_GRID [k*k, D_v] (row-major cells); a None leaves its column out."""
    spec = {}
    if tokens is not None:
        spec[KEPLER_TOKENS] = {"dtype": "float32", "shape": tuple(tokens), "names": ["query", "channel"]}
    if patch_grid is not None:
        k, vision_dim = patch_grid
        spec[KEPLER_PATCH_GRID] = {"dtype": "float32", "shape": (k * k, vision_dim), "names": ["cell", "channel"]}
    return spec
