"""The two state corruptions of the paper's invalid-state test (Section "Downstream capabilities").

Both act on the raw state columns (`monitor.state_columns.state_columns` layout) of held-out frames; the
camera frame stays, so a detector must notice that state and vision disagree.

- out_of_range: each frame gets one stream pushed outside the robot's valid range, the stream drawn
  uniformly from those the robot has: a random half of the joints beyond their limit (schema
  `joint_limits_rad`, widened to the observed extent where the data already exceed it, so the value
  is outside both) by 0.2-0.8 rad; the gripper at 1.3-2x its stroke (schema `gripper_stroke_m`, else
  the observed maximum); or, with a F/T sensor, the force/torque of every filled window row at 2-4x
  its observed maximum magnitude with a random sign. A joint whose limit spans a full turn or more
  (UR5: +-2 pi) cannot leave it in the sin/cos encoding, so it is never drawn.
- scene_swap: the whole state (joints, velocities, F/T window) replaced by that of a random held-out
  frame of another scene (episode) of the same robot (none when the robot has one held-out scene).
"""

from __future__ import annotations

import numpy as np

from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.robots import RobotSchema

JOINT_MARGIN_RAD = (0.2, 0.8)
GRIPPER_FACTOR = (1.3, 2.0)
FT_FACTOR = (2.0, 4.0)


def _wrappable(lo: float, hi: float) -> bool:
    return hi - lo < 2 * np.pi  # a limit range of a full turn is invisible to sin/cos once exceeded


def out_of_range(columns: dict[str, np.ndarray], rows: np.ndarray, robot: RobotSchema, observed: dict[str, np.ndarray],
                 rng: np.random.Generator) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Corrupted copies of `rows` of `columns` and the stream pushed per row ([len(rows)] str)."""
    out = {k: v[rows].copy() for k, v in columns.items()}
    state, dof = out[kf.STATE], robot.dof
    limits = np.array(robot.joint_limits_rad) if robot.joint_limits_rad else np.tile([-np.pi, np.pi], (dof, 1))
    lo = np.minimum(limits[:, 0], observed["joint_min"][:dof])
    hi = np.maximum(limits[:, 1], observed["joint_max"][:dof])
    movable = np.flatnonzero([_wrappable(a, b) for a, b in zip(lo, hi)])
    streams = (["joints"] if len(movable) else []) + ["gripper"] + (["ft"] if robot.force_sensor else [])
    kinds = np.array(streams)[rng.integers(len(streams), size=len(rows))]
    stroke = robot.gripper_stroke_m or float(observed["gripper_max"])
    for i, kind in enumerate(kinds):
        if kind == "joints":
            pick = rng.choice(movable, size=max(1, len(movable) // 2), replace=False)
            margin = rng.uniform(*JOINT_MARGIN_RAD, size=len(pick))
            up = rng.random(len(pick)) < 0.5
            state[i, pick] = np.where(up, hi[pick] + margin, lo[pick] - margin)
        elif kind == "gripper":
            state[i, kf.MAX_JOINTS] = stroke * rng.uniform(*GRIPPER_FACTOR)
        else:
            filled = out[kf.EE_WINDOW_MASK][i] > 0.5
            sign = rng.choice([-1.0, 1.0], size=kf.FT_DIM)
            out[kf.EE_WINDOW][i, filled, : kf.FT_DIM] = sign * observed["ft_absmax"] * rng.uniform(*FT_FACTOR, size=kf.FT_DIM)
    return out, kinds


def observed_ranges(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-channel extent of the valid data: joint min/max [7], gripper max, F/T max |value| [6]."""
    state = columns[kf.STATE]
    filled = columns[kf.EE_WINDOW_MASK] > 0.5
    ft = np.abs(columns[kf.EE_WINDOW][..., : kf.FT_DIM][filled])
    return {"joint_min": state[:, : kf.MAX_JOINTS].min(0), "joint_max": state[:, : kf.MAX_JOINTS].max(0),
            "gripper_max": state[:, kf.MAX_JOINTS].max(), "ft_absmax": ft.max(0) if len(ft) else np.ones(kf.FT_DIM)}


def scene_swap(columns: dict[str, np.ndarray], rows: np.ndarray, scenes: np.ndarray, donors: dict[str, np.ndarray],
               donor_scenes: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray] | None:
    """`rows` with their whole state taken from random donor frames of another scene (None if no other scene).

    `scenes` [N] labels the rows of `columns`; `donors` / `donor_scenes` are the same robot's donor pool."""
    if len(np.unique(donor_scenes)) < 2:
        return None
    out = {k: v[rows].copy() for k, v in columns.items()}
    for i, row in enumerate(rows):
        candidates = np.flatnonzero(donor_scenes != scenes[row])
        pick = candidates[rng.integers(len(candidates))]
        for key in out:
            out[key][i] = donors[key][pick]
    return out
