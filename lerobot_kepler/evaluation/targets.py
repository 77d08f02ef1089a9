"""Probe targets of a dataset's rows (paper, "Robot-state recovery" and "Force isolated from pose").

Converted datasets (the Kepler data contract, a robot with a schema) get the paper's groups, in the
packet's own encodings (`lerobot_kepler.spec.packet`), so a probe target is exactly what the encoder saw:

| target  | columns | contents |
|---------|---------|----------|
| `motor` | 2*dof + 1 | [sin q_j, cos q_j] per actuated joint, then symlog gripper width (mm) |
| `ee`    | 15 | symlog F/T (6), symlog TCP xyz (3), TCP 6-D rotation (6); robots with a F/T sensor only |
| `force` | 6  | ee[0:6] |
| `pose`  | 9  | ee[6:15] |
| `force_perp_pose` | 6 | force minus its least-squares fit on pose (fit on the robot's train rows; `add_force_perp_pose`) |
| `gripper` | label | closed (1) / open (0): width below the midpoint of the robot's train width range |

Any other LeRobot dataset gets `state` (all of `observation.state`) and `force` (every per-row
feature whose name mentions force, torque, wrench or ft), or user `TargetSpec`s (feature + indices).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.encodings import sincos_to_angle
from lerobot_kepler.spec.packet import ee_block, motor_grid
from lerobot_kepler.spec.robots import GRIPPER_ROW

from lerobot_kepler.data.datasets import ProbeDataset

FORCE_NAME = re.compile(r"force|torque|wrench|(^|[._])ft($|[._])")
CONVERTED_COLUMNS = (kf.STATE, kf.JOINT_VELOCITY, kf.TCP_POSE, kf.FORCE_TORQUE)


@dataclass(frozen=True)
class TargetSpec:
    """A user target: columns `indices` (None = all) of per-row feature `feature`, probed as `name`."""

    name: str
    feature: str
    indices: tuple[int, ...] | None = None

    @classmethod
    def parse(cls, text: str) -> TargetSpec:
        """"name=feature" or "name=feature:0,1,2" (CLI form)."""
        name, _, rest = text.partition("=")
        feature, _, idx = rest.partition(":")
        if not name or not feature:
            raise ValueError(f"target {text!r}: expected NAME=FEATURE[:i,j,...]")
        return cls(name, feature, tuple(int(i) for i in idx.split(",")) if idx else None)


def is_converted(data: ProbeDataset) -> bool:
    return data.robot is not None and all(c in data.columns for c in CONVERTED_COLUMNS)


def motor_target(data: ProbeDataset) -> np.ndarray:
    """[N, 2*dof + 1]: sin/cos of each actuated joint, then the encoded gripper width."""
    grid, _ = motor_grid(data.columns[kf.STATE], data.columns[kf.JOINT_VELOCITY], data.robot)
    joints = grid[:, : data.robot.dof, 0:2].reshape(len(grid), -1)
    return np.concatenate([joints, grid[:, GRIPPER_ROW, 0:1]], 1).astype(np.float64)


def joint_angles(motor: np.ndarray, dof: int) -> np.ndarray:
    """Motor-target columns (true or predicted) [N, 2*dof + 1] -> joint angles [N, dof] via atan2."""
    sincos = motor[:, : 2 * dof].reshape(len(motor), dof, 2)
    return sincos_to_angle(sincos)


def ee_target(data: ProbeDataset) -> np.ndarray:
    """[N, 15] the current frame's F/T and TCP pose, encoded as one ee-block row."""
    row = np.concatenate([data.columns[kf.FORCE_TORQUE], data.columns[kf.TCP_POSE]], 1)[:, None, :]
    block, _ = ee_block(row.astype(np.float32), np.ones(row.shape[:2], np.float32), data.robot)
    return block[:, 0].astype(np.float64)


def partial_out(force: np.ndarray, pose: np.ndarray, train: np.ndarray, ridge: float = 1e-6) -> np.ndarray:
    """force - (pose-linear fit of force, with intercept, fit on `train` rows), all rows [N, 6]."""
    design = np.concatenate([pose, np.ones((len(pose), 1))], 1)
    a = design[train]
    coef = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ force[train])
    return force - design @ coef


def gripper_labels(data: ProbeDataset) -> np.ndarray:
    """[N] bool, True = closed: width below the midpoint of this dataset's train width range
    (gripper models report widths on their own scales, so the threshold is per dataset; a dataset
    wholly held out uses its own range, which fixes only the threshold, not the probe)."""
    width = data.columns[kf.STATE][:, GRIPPER_ROW]
    reference = width[~data.held_out] if (~data.held_out).any() else width
    return width < (reference.min() + reference.max()) / 2.0


def _generic(data: ProbeDataset, specs) -> dict[str, np.ndarray]:
    out = {}
    if specs:
        for spec in specs:
            if spec.feature not in data.columns:
                raise ValueError(f"{data.root}: target {spec.name!r} names feature {spec.feature!r}, not in {sorted(data.columns)}")
            values = data.columns[spec.feature].reshape(len(data), -1).astype(np.float64)
            out[spec.name] = values if spec.indices is None else values[:, list(spec.indices)]
        return out
    if kf.STATE in data.columns:
        out["state"] = data.columns[kf.STATE].reshape(len(data), -1).astype(np.float64)
    force = [k for k in sorted(data.columns) if FORCE_NAME.search(k.lower())]
    if force:
        out["force"] = np.concatenate([data.columns[k].reshape(len(data), -1) for k in force], 1).astype(np.float64)
    if not out:
        raise ValueError(f"{data.root}: no observation.state or force/torque feature; pass targets explicitly")
    return out


def regression_targets(data: ProbeDataset, specs: list[TargetSpec] | None = None) -> dict[str, np.ndarray]:
    """Target name -> [N, T] float64 for one dataset (see module docstring)."""
    if specs or not is_converted(data):
        return _generic(data, specs)
    out = {"motor": motor_target(data)}
    if data.robot.force_sensor:
        ee = ee_target(data)
        out.update(ee=ee, force=ee[:, : kf.FT_DIM], pose=ee[:, kf.FT_DIM :])
    return out


def add_force_perp_pose(targets: dict[str, np.ndarray], train: np.ndarray) -> dict[str, np.ndarray]:
    """Add `force_perp_pose` (force with pose partialled out, fit on `train` rows) when force and
    pose exist. Called on a robot's concatenated rows, so a configuration that lies wholly on one
    side of the split still gets the robot's train-row fit."""
    if "force" in targets and "pose" in targets and train.any():
        targets["force_perp_pose"] = partial_out(targets["force"], targets["pose"], train)
    return targets
