"""The robosuite env a recording runs in, and the Kepler streams read from its MuJoCo state at each control step.

Control: robosuite's OSC_POSE arm controller with absolute targets in the world frame (the scripts give
operational-space waypoints), at CONTROL_HZ = 100, the rate of RH20T's wrist stream; each control step
advances the physics 5 x 2 ms. The camera ticks every CONTROL_HZ / FPS = 10 control steps (10 Hz).

Rendering is headless (MUJOCO_GL=egl unless set; osmesa also works) by a MuJoCo renderer of the frame's size
(robosuite's own offscreen context is not made: it costs seconds per env), with the shadow map, MSAA and
reflections off as in the MetaWorld env plugin (they dominate a small frame's render time on a CPU).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from converters.robosuite.wrench import WristSensor
from lerobot_kepler.spec import features as kf

CONTROL_HZ = 100  # operational-space control and the wrist samples of the ee window
FPS = 10  # camera frames (dataset rows) per second
STEPS_PER_FRAME = CONTROL_HZ // FPS  # wrist samples per camera tick: rows of the ee window that are filled
CAMERA = "agentview"
ROBOTS = ("Panda", "UR5e", "IIWA", "Kinova3")  # the four sensored arms standing in for RH20T's four
TASKS = ("Lift", "Door", "Wipe")
ROBOT_TYPE = {robot: f"robosuite_{robot.lower()}" for robot in ROBOTS}  # lerobot_kepler/spec/schemas/robots.json
UNLIMITED_JOINT_RAD = 2 * np.pi  # a continuous joint's range in a robot schema: one turn each way (as for ur5)


def make_env(robot: str, task: str, seed: int):
    """A fresh robosuite env of `task` with `robot`, its layout drawn from `seed` (robosuite's env rng)."""
    import robosuite
    from robosuite.controllers import load_composite_controller_config

    config = load_composite_controller_config(controller="BASIC", robot=robot)
    arm = config["body_parts"]["right"]
    arm.update(input_type="absolute", input_ref_frame="world")
    config["body_parts"] = {"right": arm}  # a single fixed arm: the other parts' configs would only be dropped, with a warning
    options = {"use_latch": False} if task == "Door" else {}  # the door opens by pulling its handle
    env = robosuite.make(task, robots=robot, controller_configs=config, has_renderer=False,
                         has_offscreen_renderer=False, use_camera_obs=False, use_object_obs=False,
                         control_freq=CONTROL_HZ, horizon=10**9, ignore_done=True, hard_reset=False,
                         seed=seed, **options)
    env.reset()
    return env


class Streams:
    """The Kepler streams of one env, read after each control step (`sample`) or at a camera tick (`render`)."""

    def __init__(self, env, size: int):
        self.env, self.size = env, size
        self.model, self.data = env.sim.model._model, env.sim.data._data
        robot = env.robots[0]
        self.robot = robot
        gripper = robot.gripper["right"]
        self.joints = [self.model.joint(j).id for j in robot.robot_joints]
        self.qpos = [int(self.model.jnt_qposadr[j]) for j in self.joints]
        self.qvel = [int(self.model.jnt_dofadr[j]) for j in self.joints]
        self.tcp_site = self.model.site(gripper.important_sites["grip_site"]).id
        self.base = self.model.body(robot.robot_model.root_body).id
        pads = gripper.important_geoms
        self.pads = [self.model.geom(pads[k][0]).id for k in ("left_fingerpad", "right_fingerpad")] if pads.get("left_fingerpad") else None
        sensors = gripper.important_sensors
        self.sensor = WristSensor(self.model, self.data, sensors["force_ee"], sensors["torque_ee"])
        self.tool_geoms = {self.model.geom(g).id for g in gripper.contact_geoms}
        self.robot_geoms = self.tool_geoms | {self.model.geom(g).id for g in robot.robot_model.contact_geoms}
        self.model.vis.quality.shadowsize = 0  # before the render context exists, which allocates them
        self.model.vis.quality.offsamples = 0
        self.renderer = mujoco.Renderer(self.model, height=size, width=size)

    def base_rot(self) -> np.ndarray:
        return self.data.xmat[self.base].reshape(3, 3)

    def tcp_pose(self) -> np.ndarray:
        """The gripper site's pose in the robot base frame, [7]: x y z (m), qw qx qy qz (qw >= 0)."""
        rot_b = self.base_rot()
        pos = rot_b.T @ (self.data.site_xpos[self.tcp_site] - self.data.xpos[self.base])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (rot_b.T @ self.data.site_xmat[self.tcp_site].reshape(3, 3)).ravel())
        quat = -quat if quat[0] < 0 else quat  # q and -q are one rotation: one sign, so the stream is continuous
        return np.concatenate([pos, quat]).astype(np.float32)

    def gripper_width(self) -> float:
        """Distance of the finger pads (m); 0 for a tool without fingers (Wipe's wiping head)."""
        if self.pads is None:
            return 0.0
        return float(np.linalg.norm(self.data.geom_xpos[self.pads[0]] - self.data.geom_xpos[self.pads[1]]))

    def in_contact(self) -> bool:
        """Whether the tool (gripper or wiping head) touches anything that is not the robot."""
        for c in self.data.contact[: self.data.ncon]:
            a, b = int(c.geom1), int(c.geom2)
            if (a in self.tool_geoms and b not in self.robot_geoms) or (b in self.tool_geoms and a not in self.robot_geoms):
                return True
        return False

    def sample(self) -> dict[str, np.ndarray]:
        """This control step's wrist sample and joint state."""
        q = np.zeros(kf.MAX_JOINTS, np.float32)
        dq = np.zeros(kf.MAX_JOINTS, np.float32)
        q[: len(self.qpos)] = self.data.qpos[self.qpos]  # zero past the arm's DOF (UR5e: 6)
        dq[: len(self.qvel)] = self.data.qvel[self.qvel]
        return {"q": q, "dq": dq, "width": np.float32(self.gripper_width()), "tcp": self.tcp_pose(),
                "ft": self.sensor.zeroed(self.base_rot()), "contact": self.in_contact()}

    def render(self) -> np.ndarray:
        """The camera frame now, [size, size, 3] uint8."""
        self.renderer.update_scene(self.data, camera=CAMERA)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()
