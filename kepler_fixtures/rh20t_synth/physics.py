"""Fake but self-consistent robot physics for synthetic RH20T scenes.

A stick-figure serial arm with the robot's DOF follows smooth joint trajectories; the TCP pose is its
forward kinematics, so TCP and joints always agree. A table plane sits at a height the TCP dips below
during part of every scene: the contact wrench is zero above the table and grows with penetration
depth (normal force, plus friction opposing the horizontal TCP velocity, plus the torque of that
force about the wrist sensor). All arrays are functions of "active" time in seconds (recording time
with gaps removed), so the motion stays continuous across a recording gap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_kepler.spec.encodings import quat_to_matrix

# Joint axes in the local link frame and link lengths (m) along local z after each joint.
_AXES = {7: "zyzyzyz", 6: "zyyzyz"}
_LINKS = {7: (0.30, 0.22, 0.20, 0.20, 0.18, 0.08, 0.07), 6: (0.30, 0.40, 0.36, 0.08, 0.09, 0.07)}
# Home pose: shoulder and elbow bent forward so the tool points down towards the table. No joint sits
# at 0 rad: there cos q is flat and even in q, so a probe target cos q_j would carry almost no signal.
_HOME = {7: (0.5, 0.75, 0.6, 1.15, -0.6, 0.85, 0.7), 6: (0.5, 0.75, 1.15, 0.85, 0.6, 0.7)}
# Joints move in SYNERGIES coordinated patterns (a fixed [dof, SYNERGIES] mixing per arm), as demonstrated
# manipulation does: every scene's poses lie on one low-dimensional family, so poses of held-out
# (cfg, task, user) groups are covered by the train groups and a read-out from pixels can generalise.
# With independent joints (earlier versions) even a raw-pixel ridge probe scored negative held-out R^2.
SYNERGIES = 2
SENSOR_TO_TCP_M = 0.10  # wrist F/T sensor sits this far behind the TCP along the tool axis
FRICTION = 0.3
CONTACT_FRACTION = 0.3  # the table height is this quantile of the scene's TCP height


def _axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotations about a local axis, [T] angles -> [T, 3, 3]."""
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(angle), np.zeros_like(angle)
    if axis == "z":
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    elif axis == "y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def forward_kinematics(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles [T, dof] (rad) -> joint points [T, dof + 1, 3] (base first, TCP last) and TCP rotation [T, 3, 3]."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    dof = q.shape[-1]
    if dof not in _AXES:
        raise ValueError(f"synthetic arm supports 6 or 7 joints, got {dof}")
    rot = np.broadcast_to(np.eye(3), (len(q), 3, 3)).copy()
    pos = np.zeros((len(q), 3))
    points = [pos.copy()]
    for i, (axis, length) in enumerate(zip(_AXES[dof], _LINKS[dof])):
        rot = rot @ _axis_rotation(axis, q[:, i])
        pos = pos + rot[:, :, 2] * length
        points.append(pos.copy())
    return np.stack(points, axis=1), rot


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] -> unit quaternions (w, x, y, z) [..., 4] with w >= 0."""
    rot = np.asarray(rot, dtype=np.float64)
    m = rot.reshape(-1, 3, 3)
    trace = np.trace(m, axis1=1, axis2=2)
    # Shepperd's method on the largest diagonal term keeps it stable for every rotation.
    cand = np.stack([trace, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    pick = cand.argmax(axis=1)
    quat = np.empty((len(m), 4))
    for k in range(4):
        sel = pick == k
        r = m[sel]
        if k == 0:
            s = np.sqrt(1.0 + trace[sel]) * 2
            vec = [(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s]
            quat[sel] = np.stack([0.25 * s, *vec], axis=1)
        else:
            i, j, n = (k - 1), k % 3, (k + 1) % 3
            s = np.sqrt(1.0 + r[:, i, i] - r[:, j, j] - r[:, n, n]) * 2
            q = np.empty((len(r), 4))
            q[:, 0] = (r[:, n, j] - r[:, j, n]) / s
            q[:, 1 + i] = 0.25 * s
            q[:, 1 + j] = (r[:, j, i] + r[:, i, j]) / s
            q[:, 1 + n] = (r[:, n, i] + r[:, i, n]) / s
            quat[sel] = q
    quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)
    return quat.reshape(rot.shape[:-2] + (4,))


def pose_matrix(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Position [..., 3] and quaternion [..., 4] -> homogeneous transforms [..., 4, 4]."""
    mat = np.zeros(np.shape(pos)[:-1] + (4, 4))
    mat[..., :3, :3] = quat_to_matrix(np.asarray(quat_wxyz, dtype=np.float64))
    mat[..., :3, 3] = pos
    mat[..., 3, 3] = 1.0
    return mat


def synergy_matrix(dof: int) -> np.ndarray:
    """[dof, SYNERGIES] joint weights of each synergy, one fixed matrix per arm; rows have unit norm."""
    mixing = np.random.default_rng([dof, 11]).uniform(-1.0, 1.0, (dof, SYNERGIES))
    return mixing / np.linalg.norm(mixing, axis=1, keepdims=True)


@dataclass(frozen=True)
class Motion:
    """Smooth joint and gripper trajectories of one scene, sums of sinusoids in active time."""

    home: np.ndarray  # [dof]
    amp: np.ndarray  # [dof, K]
    freq_hz: np.ndarray  # [dof, K]
    phase: np.ndarray  # [dof, K]
    grip_freq_hz: float
    grip_phase: float

    @classmethod
    def random(cls, dof: int, rng: np.random.Generator) -> Motion:
        """A scene's motion: SYNERGIES sinusoids (amplitude, frequency and phase drawn per scene) mixed
        into the joints by the arm's fixed synergy matrix; the gripper opens and closes on its own."""
        mixing = synergy_matrix(dof)
        amp = mixing * rng.uniform(0.25, 0.45, SYNERGIES)[None]
        phase = rng.uniform(0, 2 * np.pi, SYNERGIES)[None] + np.pi * (amp < 0)  # a negative weight is a half-turn
        return cls(
            home=np.asarray(_HOME[dof]) + rng.uniform(-0.05, 0.05, dof),
            amp=np.abs(amp),
            freq_hz=np.broadcast_to(rng.uniform(0.2, 0.6, SYNERGIES), (dof, SYNERGIES)).copy(),
            phase=phase,
            grip_freq_hz=float(rng.uniform(0.3, 0.8)),
            grip_phase=float(rng.uniform(0, 2 * np.pi)),
        )

    def _wave(self, t: np.ndarray, derivative: int) -> np.ndarray:
        w = 2 * np.pi * self.freq_hz  # [dof, K]
        arg = w[None] * np.asarray(t, dtype=np.float64)[:, None, None] + self.phase[None]
        terms = [np.sin, np.cos, lambda a: -np.sin(a)][derivative](arg) * self.amp[None] * w[None] ** derivative
        return terms.sum(-1)

    def joints(self, t: np.ndarray) -> np.ndarray:
        """Joint positions [T, dof] (rad) at active times t [T] (s)."""
        return self.home[None] + self._wave(t, 0)

    def joint_velocity(self, t: np.ndarray) -> np.ndarray:
        return self._wave(t, 1)

    def joint_acceleration(self, t: np.ndarray) -> np.ndarray:
        return self._wave(t, 2)

    def gripper_mm(self, t: np.ndarray) -> np.ndarray:
        """Measured gripper width [T] in mm within 5..105 of the 0..110 range."""
        return 55.0 + 50.0 * np.sin(2 * np.pi * self.grip_freq_hz * np.asarray(t, dtype=np.float64) + self.grip_phase)


@dataclass(frozen=True)
class Table:
    z: float  # table surface height in the base frame (m)
    stiffness_n_per_m: float


def place_table(motion: Motion, duration_s: float, peak_force_n: float) -> Table:
    """A table the TCP dips under for CONTACT_FRACTION of the scene, pressing at most `peak_force_n`."""
    t = np.linspace(0.0, duration_s, 400)
    heights = forward_kinematics(motion.joints(t))[0][:, -1, 2]
    z = float(np.quantile(heights, CONTACT_FRACTION))
    return Table(z=z, stiffness_n_per_m=peak_force_n / max(z - float(heights.min()), 1e-3))


def contact_wrench(motion: Motion, t: np.ndarray, table: Table) -> np.ndarray:
    """True contact wrench at the wrist sensor, base frame, [T, 6] = Fx Fy Fz (N), Tx Ty Tz (N·m).

    Zero while the TCP is above the table; the normal force grows linearly with penetration depth.
    """
    t = np.asarray(t, dtype=np.float64)
    points, rot = forward_kinematics(motion.joints(t))
    tcp = points[:, -1]
    normal = table.stiffness_n_per_m * np.clip(table.z - tcp[:, 2], 0.0, None)
    # Horizontal TCP velocity by central difference of the forward kinematics.
    eps = 1e-3
    ahead, _ = forward_kinematics(motion.joints(t + eps))
    behind, _ = forward_kinematics(motion.joints(t - eps))
    vel_xy = (ahead[:, -1, :2] - behind[:, -1, :2]) / (2 * eps)
    speed = np.linalg.norm(vel_xy, axis=1, keepdims=True)
    direction = vel_xy / np.maximum(speed, 1e-6) * np.tanh(speed / 0.01)
    force = np.concatenate([-FRICTION * normal[:, None] * direction, normal[:, None]], axis=1)
    lever = rot[:, :, 2] * SENSOR_TO_TCP_M  # from the sensor to the contact point
    torque = np.cross(lever, force)
    return np.concatenate([force, torque], axis=1)
