"""State columns of a dataset as chunk packets, for converted datasets and any LeRobot dataset with a schema.

A converted dataset carries the whole data contract (lerobot_kepler.spec.features). Another LeRobot
dataset needs a robot type with a schema (lerobot_kepler.spec.robots) and `observation.state` laid out as
the arm joints (rad) then the gripper width (m), either `dof + 1` or `STATE_DIM` wide; absent streams
(joint velocity, the F/T window) enter as invalid tokens, exactly as a hardware-absent sensor does.
"""

from __future__ import annotations

import numpy as np
import torch

from lerobot_kepler.spec import features as kf
from lerobot_kepler.data.datasets import ProbeDataset
from lerobot_kepler.spec.packet import build_packet

STATE_COLUMNS = (kf.STATE, kf.JOINT_VELOCITY, kf.EE_WINDOW, kf.EE_WINDOW_MASK)


def state_columns(data: ProbeDataset) -> dict[str, np.ndarray]:
    """The packet's source columns [N, ...] in the data-contract layout (missing streams zero-filled)."""
    if data.robot is None:
        raise ValueError(f"{data.root}: robot_type {data.robot_type!r} has no Kepler robot schema; declare it "
                         "(lerobot_kepler.spec.robots.register_robots_file) to monitor this dataset")
    if kf.STATE not in data.columns:
        raise ValueError(f"{data.root}: no {kf.STATE} column, so there is no robot state to monitor")
    raw = np.asarray(data.columns[kf.STATE], dtype=np.float32).reshape(len(data), -1)
    n, dof = len(data), data.robot.dof
    if raw.shape[1] == kf.STATE_DIM:
        state = raw
    elif raw.shape[1] == dof + 1:  # joints then gripper: pad the joint rows to the contract's 7
        state = np.zeros((n, kf.STATE_DIM), np.float32)
        state[:, :dof], state[:, kf.MAX_JOINTS] = raw[:, :dof], raw[:, dof]
    else:
        raise ValueError(f"{data.root}: {kf.STATE} has width {raw.shape[1]}; robot {data.robot.name!r} "
                         f"(dof={dof}) needs {dof + 1} (joints, gripper) or {kf.STATE_DIM}")
    out = {kf.STATE: state}
    for key in STATE_COLUMNS[1:]:  # absent streams are zero-filled (features.PACKET_STREAM_SHAPES)
        out[key] = np.asarray(data.columns[key], np.float32) if key in data.columns else np.zeros((n, *kf.PACKET_STREAM_SHAPES[key]), np.float32)
    return out


def packets(columns: dict[str, np.ndarray], rows: np.ndarray, robot) -> dict[str, torch.Tensor]:
    """Chunk packet (motor, masks, ee) of `rows` of `columns` (`state_columns` layout)."""
    frame = {k: torch.as_tensor(np.ascontiguousarray(columns[k][rows])) for k in STATE_COLUMNS}
    frame[kf.SOURCE_TIMESTAMP_MS] = torch.zeros(len(rows), dtype=torch.int64)
    packet = build_packet(frame, robot)
    return {k: packet[k] for k in ("motor", "motor_mask", "ee", "ee_mask")}
