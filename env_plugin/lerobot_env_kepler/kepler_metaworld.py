"""`KeplerMetaworldEnv`: LeRobot's MetaWorld env with the Kepler data contract's streams and a fast renderer.

Picked in `lerobot-eval` / `lerobot-train` with `--env.type=kepler_metaworld --env.task=reach-v3`
(`configuration_kepler_metaworld.py`); LeRobot's CLIs load this plugin by its distribution name.

Why a plugin and not `--env.type=metaworld`: LeRobot's env feeds the policy `agent_pos` (hand xyz +
gripper, 4-d) as `observation.state`, while the Kepler contract's `observation.state` is the 7 joint
angles + gripper width (8-d) the encoder trains on. This env subclasses LeRobot's `MetaworldEnv` (same
MT1 task construction, corner2 camera, image flip, seeding and success flag) and returns `agent_pos` =
the Kepler state plus every other Kepler stream as extra keys, which LeRobot's `preprocess_observation`
passes through as `observation.<key>`. So the recorder (converters.metaworld.record) and `lerobot-eval`
produce the same features from the same code, and the dataset keeps the contract's names unchanged.

Streams MetaWorld itself does not give:
- F/T: a simulated wrist sensor, the contact wrench on the hand in the base frame, as the TCP pose (`wrist_ft.py`), at every
  physics step. `observation.force_torque` is the wrench at the frame; `observation.ee_window` holds the
  `frame_skip` physics steps of the control tick that led to the frame (F/T + TCP pose per step, mask 1),
  each row the state at the start of its step, so `ee_window_dt_ms` = sample time - frame time, the data
  contract's dt, runs -12.5 .. -2.5 ms: a causal window [t_prev, t_now), what `lerobot-eval` can observe
  (RH20T's rows follow their tick instead, dt >= 0; the encoder reads neither dt).
- The scene, `observation.scene_state` [17] (SCENE_NAMES), from MetaWorld's 39-d observation: object 1's
  position and quaternion (obs[4:11]), object 2's (obs[11:18], zeros for a one-object task, which
  `observation.scene_state_mask` marks absent, as a quaternion MetaWorld gives as zeros: the stick tasks'
  second "object" is a site with a position only) and the goal position (obs[36:39]; absent where the task
  hides it, MetaWorld's partially observable mode). The quaternions are MetaWorld's own, whose component
  order differs by task (scipy's x y z w for some, MuJoCo's w x y z for others). It is a training target of
  the encoder, never a policy input (lerobot_kepler.spec.features).

Rendering: LeRobot's env renders 480x480 with MuJoCo's default 4096² shadow map and 4x MSAA, about
107 ms a frame on a 2-core CPU with EGL/mesa (llvmpipe); the shadow pass dominates and does not shrink
with the image. Here the shadow map and MSAA are off (`fast_render`) and the frame is rendered at the
observation size: about 9 ms at 128x128 (env_plugin/README.md has the measurements).
"""

from __future__ import annotations

import difflib
import json
import os
from typing import Any

# Headless rendering: EGL (mesa's llvmpipe on a CPU machine) unless the user chose another backend.
os.environ.setdefault("MUJOCO_GL", "egl")

import metaworld
import mujoco
import numpy as np
from gymnasium import spaces
from lerobot.envs.metaworld import TASK_DESCRIPTIONS, MetaworldEnv

from lerobot_env_kepler.constants import CAMERA, DEFAULT_MAX_STEPS, DEFAULT_SIZE, FPS
from lerobot_env_kepler.wrist_ft import SubstepRecorder, hand_wrench, tcp_pose
from lerobot_kepler.spec import features as kf

SAWYER_JOINTS = [f"right_j{i}" for i in range(7)]
PADS = ("rightpad", "leftpad")  # gripper width = distance of the finger pads, as MetaWorld's own obs

# observation.scene_state: (names, slice of MetaWorld's 39-d observation), metaworld 3.0.0's sawyer_xyz_env.py
# `_get_obs` = [hand xyz, gripper, 14 padded object entries, the same 18 of the previous step, goal xyz].
SCENE_PARTS = (("obj1", ("x", "y", "z", "q0", "q1", "q2", "q3"), slice(4, 11)),
               ("obj2", ("x", "y", "z", "q0", "q1", "q2", "q3"), slice(11, 18)),
               ("goal", ("x", "y", "z"), slice(36, 39)))
SCENE_NAMES = [f"{part}_{name}" for part, names, _ in SCENE_PARTS for name in names]
SCENE_DIM = len(SCENE_NAMES)  # 17

# Extra observation keys -> (data-contract feature, per-frame shape). agent_pos is observation.state.
STREAM_KEYS = {
    "joint_velocity": kf.JOINT_VELOCITY,
    "tcp_pose": kf.TCP_POSE,
    "force_torque": kf.FORCE_TORQUE,
    "ee_window": kf.EE_WINDOW,
    "ee_window_mask": kf.EE_WINDOW_MASK,
    "ee_window_dt_ms": kf.EE_WINDOW_DT_MS,
    "source_timestamp_ms": kf.SOURCE_TIMESTAMP_MS,
    "scene_state": kf.SCENE_STATE,
    "scene_state_mask": kf.SCENE_STATE_MASK,
}


def canonical_task(task: str) -> str:
    """'metaworld-reach-v3' or 'reach-v3' -> 'reach-v3'; an unknown MT1 name is one clear error that
    offers the closest names (or a few examples, not the whole list of ~50)."""
    name = task.replace("metaworld-", "")
    if name not in TASK_DESCRIPTIONS:
        close = difflib.get_close_matches(name, sorted(TASK_DESCRIPTIONS), n=3)
        hint = (f"did you mean {' or '.join(map(repr, close))}?" if close else
                f"not one of the {len(TASK_DESCRIPTIONS)} MT1 tasks (e.g. reach-v3, push-v3, drawer-close-v3)")
        raise ValueError(f"--task {task!r}: not a MetaWorld MT1 task; {hint}")
    return name


def scene_streams(env, raw_obs: np.ndarray) -> dict[str, np.ndarray]:
    """observation.scene_state [17] and its mask from MetaWorld's 39-d observation (SCENE_PARTS): object 2
    is absent for a one-object task, a quaternion where MetaWorld gives zeros (no unit quaternion is zero),
    the goal where the task hides it."""
    scene = np.concatenate([raw_obs[part] for _, _, part in SCENE_PARTS]).astype(np.float32)
    mask = np.ones(SCENE_DIM, dtype=np.float32)
    objects = len(env._get_pos_objects()) // 3  # MetaWorld pads a missing second object with zeros
    for k in range(2):
        if k >= objects:
            mask[7 * k: 7 * k + 7] = 0
        elif not scene[7 * k + 3: 7 * k + 7].any():
            mask[7 * k + 3: 7 * k + 7] = 0
    if env._partially_observable:  # MetaWorld zeroes the goal of the observation
        mask[14:] = 0
    return {"scene_state": scene, "scene_state_mask": mask}


def kepler_streams(env, step_index: int, fps: float, substeps: np.ndarray, hand: np.ndarray) -> dict[str, np.ndarray]:
    """The Kepler streams of the MuJoCo state now: state [8], joint velocity [7], TCP pose [7], the wrist
    wrench [6] and the ee window of the control tick's physics steps `substeps` [k, 13] (module docstring)."""
    data = env.data
    q = np.array([data.joint(j).qpos[0] for j in SAWYER_JOINTS], dtype=np.float32)
    dq = np.array([data.joint(j).qvel[0] for j in SAWYER_JOINTS], dtype=np.float32)
    width = np.float32(np.linalg.norm(data.body(PADS[0]).xpos - data.body(PADS[1]).xpos))
    rows = substeps[-kf.EE_WINDOW_ROWS:]
    window = np.zeros((kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM), dtype=np.float32)
    window[: len(rows)] = rows
    mask, dt = np.zeros(kf.EE_WINDOW_ROWS, dtype=np.float32), np.zeros(kf.EE_WINDOW_ROWS, dtype=np.float32)
    mask[: len(rows)] = 1.0
    # row i is the state at the start of physics step i of the tick, len(rows) - i steps before the frame
    dt[: len(rows)] = (np.arange(len(rows)) - len(rows)) * env.model.opt.timestep * 1000.0
    return {
        "agent_pos": np.concatenate([q, [width]]).astype(np.float32),
        "joint_velocity": dq,
        "tcp_pose": tcp_pose(data),
        "force_torque": hand_wrench(env.model, data, hand),
        "ee_window": window,
        "ee_window_mask": mask,
        "ee_window_dt_ms": dt,
        "source_timestamp_ms": np.array([round(step_index * 1000.0 / fps)], dtype=np.int64),
    }


def free_render_contexts(env) -> None:
    """Free the MuJoCo render contexts of a MuJoCo env's viewers, each in its own GL context, before the env
    is closed. gymnasium's close frees the GL contexts only; a render context left to the garbage collector
    runs mjr_freeContext in whichever GL context is current then, another env's, and deletes that env's
    framebuffer (GL names are the same in every context): its frames come back black from then on."""
    for viewer in env.mujoco_renderer._viewers.values():
        viewer.make_context_current()
        viewer.con.free()


def make_fast(model) -> None:
    """Drop the 4096² shadow map and MSAA before the render context exists (they are allocated with it)."""
    model.vis.quality.shadowsize = 0
    model.vis.quality.offsamples = 0


class KeplerMetaworldEnv(MetaworldEnv):
    """LeRobot's MetaworldEnv; observations {"pixels": {"primary": HxWx3 uint8}, "agent_pos": Kepler state
    [8], <STREAM_KEYS>}; `info["is_success"]` and the auto-reset on success are LeRobot's."""

    def __init__(self, task: str, size: int = DEFAULT_SIZE, fast_render: bool = True,
                 max_episode_steps: int = DEFAULT_MAX_STEPS, fps: float = FPS, episode_log: str | None = None,
                 **kwargs):
        super().__init__(task=canonical_task(task), obs_type="pixels_agent_pos", observation_width=size,
                         observation_height=size, visualization_width=size, visualization_height=size, **kwargs)
        self.fast_render = fast_render
        self.fps = fps
        self._max_episode_steps = max_episode_steps
        self._step_index = 0
        self._seed = None
        self._substeps = SubstepRecorder()
        self.episode_log = episode_log  # .jsonl: the env's own record of resets and is_success steps
        stream_spaces = {
            "agent_pos": spaces.Box(-np.inf, np.inf, (kf.STATE_DIM,), np.float32),
            "joint_velocity": spaces.Box(-np.inf, np.inf, (kf.MAX_JOINTS,), np.float32),
            "tcp_pose": spaces.Box(-np.inf, np.inf, (kf.TCP_DIM,), np.float32),
            "force_torque": spaces.Box(-np.inf, np.inf, (kf.FT_DIM,), np.float32),
            "ee_window": spaces.Box(-np.inf, np.inf, (kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM), np.float32),
            "ee_window_mask": spaces.Box(0, 1, (kf.EE_WINDOW_ROWS,), np.float32),
            "ee_window_dt_ms": spaces.Box(-np.inf, np.inf, (kf.EE_WINDOW_ROWS,), np.float32),
            "source_timestamp_ms": spaces.Box(0, np.iinfo(np.int64).max, (1,), np.int64),
            "scene_state": spaces.Box(-np.inf, np.inf, (SCENE_DIM,), np.float32),
            "scene_state_mask": spaces.Box(0, 1, (SCENE_DIM,), np.float32),
        }
        self.observation_space = spaces.Dict(
            {"pixels": spaces.Dict({CAMERA: spaces.Box(0, 255, (size, size, 3), np.uint8)}), **stream_spaces}
        )

    def _ensure_env(self) -> None:
        """LeRobot's `_ensure_env` (lerobot/envs/metaworld.py) with the render size and fast settings."""
        if self._env is not None:
            return
        mt1 = metaworld.MT1(self._env_name, seed=42)
        env = mt1.train_classes[self._env_name](render_mode="rgb_array", camera_name=self.camera_name,
                                                 width=self.observation_width, height=self.observation_height)
        env.set_task(mt1.train_tasks[0])
        if self.camera_name == "corner2":
            env.model.cam_pos[2] = [0.75, 0.075, 0.7]
        if self.fast_render:
            make_fast(env.model)
        self._substeps.install(env)  # before the first reset: every physics step is read
        env.reset()
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        self._env = env

    def _render_frame(self) -> np.ndarray:
        viewer = self._env.mujoco_renderer._get_viewer("rgb_array")
        if self.fast_render:
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            viewer.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        # gymnasium's offscreen viewer renders into whichever GL context is current: with several envs in one
        # process (a vector env, a replay beside a recording) the last one made, or none once another is closed
        # (mujoco.egl's GLContext.free releases the thread's context)
        viewer.make_context_current()
        image = self._env.render()
        if self.camera_name == "corner2":
            image = np.flip(image, (0, 1))  # LeRobot's correction: this camera's frames are upside down
        return np.ascontiguousarray(image)

    def render(self) -> np.ndarray:
        self._ensure_env()
        return self._render_frame()

    def _format_raw_obs(self, raw_obs: np.ndarray) -> dict[str, Any]:
        self.last_raw_obs = raw_obs  # MetaWorld's 39-d observation, what the scripted expert reads
        substeps = self._substeps.take(self._env.frame_skip)  # the physics steps of the tick that led here
        return {"pixels": {CAMERA: self._render_frame()},
                **kepler_streams(self._env, self._step_index, self.fps, substeps, self._substeps.hand),
                **scene_streams(self._env, raw_obs)}

    def close(self) -> None:
        if self._env is not None:
            free_render_contexts(self._env)
        super().close()

    def _log(self, event: dict) -> None:
        if self.episode_log:
            with open(self.episode_log, "a") as f:
                f.write(json.dumps(event) + "\n")

    def reset(self, seed: int | None = None, **kwargs):
        self._step_index = 0
        if seed is not None:  # LeRobot's env resets itself (no seed) after a success: keep the episode's seed
            self._seed = int(seed)
            self._log({"event": "reset", "seed": self._seed})
        return super().reset(seed=seed, **kwargs)

    def step(self, action: np.ndarray):
        self._step_index += 1
        step_index = self._step_index
        out = super().step(action)
        if out[4]["is_success"]:
            self._log({"event": "is_success", "seed": self._seed, "step": step_index})
        return out
