"""The wrist force/torque sensor of a robosuite arm, zeroed: the reading less the static load of the tool.

robosuite puts a MuJoCo force and torque sensor (`robot.ee_force`, `robot.ee_torque`) at the gripper's
`ft_frame` site. It measures what the gripper (the sensor body's subtree) exerts on the arm, in the site's
frame: at rest in free space that is the tool's weight, which turns with the wrist's pose. A real F/T sensor
is zeroed (tared) for its tool; here the tool's static load is computed exactly from the model and removed:

    F_static = R^T (m g_up),   T_static = R^T ((c - p) x m g_up)

with m the subtree mass, c its centre of mass, p and R the site's position and orientation, g_up = -gravity.
What remains is the contact wrench plus the tool's inertial load (m a, small at the motions scripted here), so
the reading varies with contact, not with pose. RH20T's `zeroed` F/T is the same quantity from a real sensor.
"""

from __future__ import annotations

import numpy as np

from lerobot_kepler.spec import features as kf


class WristSensor:
    """Reads one arm's wrist F/T sensor; `zeroed(base_rot)` -> [6] (Fx Fy Fz N, Tx Ty Tz N·m) in the base frame."""

    def __init__(self, model, data, force_sensor: str, torque_sensor: str):
        self.model, self.data = model, data
        force = model.sensor(force_sensor)
        self.force_adr = int(force.adr[0])
        self.torque_adr = int(model.sensor(torque_sensor).adr[0])
        self.site = int(force.objid[0])
        self.body = int(model.site_bodyid[self.site])
        self.mass = float(model.body_subtreemass[self.body])  # the tool below the sensor, kg

    def raw(self) -> np.ndarray:
        """The sensor's reading in its site frame, [6]."""
        d = self.data.sensordata
        return np.concatenate([d[self.force_adr:self.force_adr + 3], d[self.torque_adr:self.torque_adr + 3]])

    def static_load(self) -> np.ndarray:
        """What the sensor reads for the tool alone at rest in this pose, [6] in the site frame."""
        rot = self.data.site_xmat[self.site].reshape(3, 3)
        weight = -self.model.opt.gravity * self.mass  # m g_up, world frame
        lever = self.data.subtree_com[self.body] - self.data.site_xpos[self.site]
        return np.concatenate([rot.T @ weight, rot.T @ np.cross(lever, weight)])

    def zeroed(self, base_rot: np.ndarray) -> np.ndarray:
        """raw - static load, rotated from the site frame into the robot base frame (base_rot: base -> world)."""
        wrench = self.raw() - self.static_load()
        to_base = base_rot.T @ self.data.site_xmat[self.site].reshape(3, 3)
        return np.concatenate([to_base @ wrench[:3], to_base @ wrench[3:]]).astype(np.float32).reshape(kf.FT_DIM)
