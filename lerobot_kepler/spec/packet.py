"""The chunk packet of the paper (Table "chunk packet"), built from a converted dataset's frame.

| key          | shape       | contents |
|--------------|-------------|----------|
| `motor`      | [..., 1, 8, 3] | rows q1..q7, gripper x [sin q, cos q, symlog dq]; gripper row [symlog width_mm, 0, 0] |
| `motor_mask` | [..., 8, 3] | True = valid (UR5: 7th joint row and velocities masked) |
| `ee`         | [..., 13, 15] | symlog F/T (6), symlog TCP xyz (3), TCP 6-D rotation (6) per high-rate sample |
| `ee_mask`    | [..., 13]   | True = filled row; all False for robots without a F/T sensor |
| `scene`      | [..., S]    | the scene vector (`observation.scene_state`), only where the dataset has one |
| `scene_mask` | [..., S]    | True = present entry (its `_mask` column, and finite) |
| `robot_id`   | [...]       | from the robot schema |
| `ts`         | [...]       | the frame's source timestamp (ms) |

The singleton time axis of `motor` is the paper's placeholder for the continuous-time extension.
Functions take one robot schema and arrays with any leading (batch) dimensions, numpy or torch.
"""

from __future__ import annotations

import numpy as np
import torch

from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.encodings import angle_to_sincos, quat_to_rot6d, symlog
from lerobot_kepler.spec.robots import GRIPPER_ROW, RobotSchema

EE_CHANNELS = kf.FT_DIM + 3 + 6  # 15
GRIPPER_MM_PER_M = 1000.0  # the grid encodes the width in mm, the unit RH20T ships


def _lib(x):
    return torch if isinstance(x, torch.Tensor) else np


def _as_bool(mask, like):
    return torch.as_tensor(mask, device=like.device) if isinstance(like, torch.Tensor) else np.asarray(mask)


def motor_grid(state, joint_velocity, robot: RobotSchema):
    """`observation.state` [..., 8] + `observation.joint_velocity` [..., 7] -> (motor [..., 8, 3], mask [..., 8, 3]).

    Invalid entries are zero in the grid, so eq. (3)'s x ⊙ v is already applied."""
    lib = _lib(state)
    q, width_m = state[..., : kf.MAX_JOINTS], state[..., GRIPPER_ROW]
    joint_rows = lib.concatenate if lib is np else torch.cat
    joints = joint_rows([angle_to_sincos(q), symlog(joint_velocity)[..., None]], -1)  # [..., 7, 3]
    gripper = lib.stack([symlog(width_m * GRIPPER_MM_PER_M), lib.zeros_like(width_m), lib.zeros_like(width_m)], -1)
    grid = joint_rows([joints, gripper[..., None, :]], -2)  # [..., 8, 3]
    mask = _as_bool(robot.motor_mask(), grid)
    mask = mask.expand(grid.shape) if lib is torch else np.broadcast_to(mask, grid.shape)
    return grid * mask, mask


def ee_block(ee_window, ee_window_mask, robot: RobotSchema):
    """`observation.ee_window` [..., 13, 13] (F/T 6 + TCP 7) + its mask [..., 13] -> (ee [..., 13, 15], ee_mask [..., 13])."""
    lib = _lib(ee_window)
    cat = lib.concatenate if lib is np else torch.cat
    ft, xyz, quat = ee_window[..., : kf.FT_DIM], ee_window[..., kf.FT_DIM : kf.FT_DIM + 3], ee_window[..., kf.FT_DIM + 3 :]
    filled = ee_window_mask > 0.5
    rot = quat_to_rot6d(quat)
    block = cat([symlog(ft), symlog(xyz), rot], -1)
    allowed = _as_bool(robot.ee_allowed(), block)
    ee_mask = filled & allowed
    return block * ee_mask[..., None], ee_mask


def scene_vector(frame: dict, feature: str = kf.SCENE_STATE):
    """`feature` [..., S] (+ its optional `<feature>_mask`) -> (scene [..., S] float32, scene_mask [..., S] bool).

    An entry is present where its mask is set and its value finite; absent entries are zero in the vector."""
    scene = frame[feature]
    lib = _lib(scene)
    scene = scene.float() if lib is torch else np.asarray(scene, dtype=np.float32)
    mask = lib.isfinite(scene)
    if (mask_key := feature + "_mask") in frame:
        mask = mask & (_as_bool(frame[mask_key], scene) > 0.5)
    zero = lib.zeros_like(scene)
    return lib.where(mask, scene, zero), mask


def build_packet(frame: dict, robot: RobotSchema, scene_feature: str | None = kf.SCENE_STATE) -> dict:
    """A converted frame (feature name -> array, with optional leading batch dims) -> chunk packet.

    `rgb` passes the image through unchanged; the encoder's frozen backbone turns it into patch tokens.
    `scene` / `scene_mask` come from `scene_feature` where the frame has it (None: never)."""
    motor, motor_mask = motor_grid(frame[kf.STATE], frame[kf.JOINT_VELOCITY], robot)
    ee, ee_mask = ee_block(frame[kf.EE_WINDOW], frame[kf.EE_WINDOW_MASK], robot)
    # LeRobot's reader squeezes (1,)-shaped features, so the timestamp arrives as [..., 1] or [...].
    ts = frame[kf.SOURCE_TIMESTAMP_MS].reshape(frame[kf.STATE].shape[:-1])
    lib = _lib(motor)
    robot_id = lib.full(ts.shape, robot.robot_id) if lib is np else torch.full(ts.shape, robot.robot_id, device=ts.device)
    packet = {
        "motor": motor[..., None, :, :],
        "motor_mask": motor_mask,
        "ee": ee,
        "ee_mask": ee_mask,
        "robot_id": robot_id,
        "ts": ts,
    }
    if scene_feature is not None and scene_feature in frame:
        packet["scene"], packet["scene_mask"] = scene_vector(frame, scene_feature)
    if kf.IMAGE in frame:
        packet["rgb"] = frame[kf.IMAGE]
    return packet
