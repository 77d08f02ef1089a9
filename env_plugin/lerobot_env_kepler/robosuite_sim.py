"""The robosuite env a recording runs in, and the Kepler streams read from its MuJoCo state at each control step.

Control: robosuite's OSC_POSE arm controller with absolute targets in the world frame (the scripts give
operational-space waypoints), at CONTROL_HZ = 100, the rate of RH20T's wrist stream; each control step
advances the physics 5 x 2 ms. The camera ticks every CONTROL_HZ / FPS = 10 control steps (10 Hz).

Rendering is headless (MUJOCO_GL=egl unless set; osmesa also works) by one `Camera` per dataset: a GL context
and MuJoCo render context of the frame's size, with the shadow map, MSAA and reflections off as in the
MetaWorld env plugin. robosuite's own offscreen context is never made, and the render context is made once
and reused by every episode's fresh env of one (arm, task): uploading the scene's textures into it takes
seconds on a software GL (Mesa llvmpipe), which a context per episode would pay again each time.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from lerobot_env_kepler.robosuite_wrench import WristSensor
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

    def __init__(self, env, camera: Camera | None):  # None: a Streams that never renders
        self.env, self.camera = env, camera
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
        return self.camera.render(self.model, self.data)


def _assets(model) -> tuple:
    """What a render context holds of a model: its meshes, textures, height fields and skins, by count and size."""
    return (model.nmesh, tuple(model.mesh_vertnum), tuple(model.mesh_facenum), model.ntex, tuple(model.tex_width),
            tuple(model.tex_height), model.nhfield, model.nskin, model.nmat)


class Camera:
    """The `CAMERA` view of a scene, [size, size, 3] uint8, rendered offscreen by one reusable render context.

    The context is made from the first model rendered and serves every later model with the same assets (the
    fresh env of each episode of one arm and task: the layout differs, the meshes and textures do not); a model
    with other assets gets a context of its own."""

    def __init__(self, size: int):
        self.size = size
        self.gl = mujoco.GLContext(size, size)
        self.context, self.assets = None, None
        self.option, self.camera = mujoco.MjvOption(), mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.rect = mujoco.MjrRect(0, 0, size, size)
        self.pixels = np.empty((size, size, 3), np.uint8)

    def _context_for(self, model) -> None:
        if self.context is not None and _assets(model) == self.assets:
            return
        if self.size > min(model.vis.global_.offwidth, model.vis.global_.offheight):
            raise ValueError(f"--size {self.size}: larger than the model's offscreen buffer "
                             f"({model.vis.global_.offwidth} x {model.vis.global_.offheight})")
        model.vis.quality.shadowsize = 0  # before the render context exists, which allocates them
        model.vis.quality.offsamples = 0
        if self.context is not None:
            self.context.free()
        self.context, self.assets = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150), _assets(model)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.scene = mujoco.MjvScene(model, maxgeom=10000)

    def render(self, model, data) -> np.ndarray:
        self.gl.make_current()  # a recording holds one Camera per dataset: this one's GL context draws
        self._context_for(model)
        self.camera.fixedcamid = model.camera(CAMERA).id
        mujoco.mjv_updateScene(model, data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        mujoco.mjr_render(self.rect, self.scene, self.context)
        mujoco.mjr_readPixels(self.pixels, None, self.rect, self.context)
        return np.flipud(self.pixels).copy()  # OpenGL's rows run bottom-up

    def close(self) -> None:
        if self.context is not None:
            self.gl.make_current()
            self.context.free()
            self.context = None
        self.gl.free()
