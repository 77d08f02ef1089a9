"""A simulated wrist force/torque sensor for MetaWorld's Sawyer: the wrench its hand receives from contacts.

The Sawyer model carries no F/T sensor, so the wrench is summed from MuJoCo's contact solution: for every
contact between a body of the hand's subtree (the hand, its claws and finger pads) and any other body,
`mujoco.mj_contactForce` gives the 6-D contact wrench in the contact frame; it is rotated to the world
frame and taken about the hand's origin (torque += r x f, r from the hand origin to the contact point): the
wrench a wrist sensor measures, expressed in the robot base frame as the data contract's other F/T source
(RH20T's force_torque_base) and the TCP pose are. MetaWorld's Sawyer base sits at the world origin,
unrotated, so base axes are world axes. Only contact forces enter (no gravity or inertia of the hand), so
the wrench is zero in free motion and grows with a push.

Sign: MuJoCo's contact frame has its normal pointing from geom1 to geom2 and the solved force acts on
geom2 along it (the reaction on geom1); the wrench here is the one acting ON the hand.

`SubstepRecorder` replaces the MuJoCo env's `_step_mujoco_simulation` (gymnasium's: set ctrl, mj_step
n times, mj_rnePostConstraint) with the same steps taken one at a time, reading the wrench and the TCP pose
after each, so a control tick of `frame_skip` physics steps yields `frame_skip` high-rate samples. The
trajectory is the one `mj_step(nstep=n)` gives, step for step.
"""

from __future__ import annotations

import mujoco
import numpy as np

from lerobot_kepler.spec import features as kf

HAND_BODY = "hand"  # agent_pos[:3] of LeRobot's env is this body's position; the TCP pose is its pose


def subtree_bodies(model, root: str) -> np.ndarray:
    """[nbody] bool: the body `root` and every body below it in the kinematic tree."""
    inside = np.zeros(model.nbody, dtype=bool)
    inside[model.body(root).id] = True
    for b in range(1, model.nbody):  # MuJoCo orders bodies so that a parent comes before its children
        inside[b] |= inside[model.body_parentid[b]]
    return inside


def tcp_pose(data) -> np.ndarray:
    """The hand's pose [7]: x y z (m), qw qx qy qz (MuJoCo's order)."""
    hand = data.body(HAND_BODY)
    return np.concatenate([hand.xpos, hand.xquat]).astype(np.float32)


def hand_wrench(model, data, hand: np.ndarray) -> np.ndarray:
    """The contact wrench acting on the bodies `hand` (subtree_bodies), [6]: Fx Fy Fz (N), Tx Ty Tz (N·m)
    in the base (= world) frame, torque about the hand origin. Contacts inside the subtree cancel and are skipped."""
    body = data.body(HAND_BODY)
    origin = body.xpos
    force, torque = np.zeros(3), np.zeros(3)
    ncon = data.ncon
    if ncon == 0:
        return np.zeros(6, dtype=np.float32)
    b1 = model.geom_bodyid[data.contact.geom1[:ncon]]
    b2 = model.geom_bodyid[data.contact.geom2[:ncon]]
    wrench = np.zeros(6)
    for i in np.flatnonzero(hand[b1] != hand[b2]):
        mujoco.mj_contactForce(model, data, int(i), wrench)
        frame = data.contact.frame[i].reshape(3, 3)  # rows: normal, two tangents (world)
        sign = 1.0 if hand[b2[i]] else -1.0  # the force acts on geom2; geom1 receives its reaction
        f, t = sign * frame.T @ wrench[:3], sign * frame.T @ wrench[3:]
        force += f
        torque += t + np.cross(data.contact.pos[i] - origin, f)
    return np.concatenate([force, torque]).astype(np.float32)


class SubstepRecorder:
    """Steps a MuJoCo env's physics one step at a time, keeping each step's (wrench [6], TCP pose [7]).

    `install(env)` replaces `env._step_mujoco_simulation`; `take(n)` returns the last n samples [k, 6 + 7]
    (k <= n) and clears them (the samples of the control tick that just ended)."""

    def __init__(self):
        self.samples: list[np.ndarray] = []
        self.hand: np.ndarray | None = None

    def install(self, env) -> None:
        self.hand = subtree_bodies(env.model, HAND_BODY)

        def step(ctrl, n_frames):  # gymnasium MujocoEnv._step_mujoco_simulation, one physics step at a time
            env.data.ctrl[:] = ctrl
            for _ in range(n_frames):
                mujoco.mj_step(env.model, env.data)
                self.samples.append(np.concatenate([hand_wrench(env.model, env.data, self.hand), tcp_pose(env.data)]))
            mujoco.mj_rnePostConstraint(env.model, env.data)

        env._step_mujoco_simulation = step

    def take(self, n: int) -> np.ndarray:
        taken = np.stack(self.samples[-n:]) if self.samples else np.zeros((0, kf.EE_SAMPLE_DIM), dtype=np.float32)
        self.samples.clear()
        return taken.astype(np.float32)
