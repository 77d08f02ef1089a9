"""One scripted episode in a fresh env: the dataset frames at the camera rate, each with its 100 Hz wrist window.

Timing: sample s_i is the state after control step i (s_0 after reset), at t_i = i * 10 ms. Frame k is the
camera tick at step 10k: its image and streams are s_10k's, its ee window rows are the wrist samples
s_10k .. s_10k+9 in [t_k, t_k+1) (F/T then TCP pose, mask 1, dt = t_i - t_k = 0, 10, ..., 90 ms; rows
10..12 are padding, mask 0), as RH20T's window is read (converters/README.md). Its action is the next tick's
joints with the gripper command applied until then (open = the schema's stroke, closed = 0 m); the last
frame's action is the joints one tick after it (the motion runs a tick past the last frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from converters.robosuite.scripts import OPEN, SCRIPTS, follow
from lerobot_env_kepler.robosuite_sim import CONTROL_HZ, STEPS_PER_FRAME, TASKS, Camera, Streams, make_env
from lerobot_kepler.spec import features as kf

TASK_TEXT = {"Lift": "lift the cube", "Door": "open the door", "Wipe": "wipe the table"}
CONTACT_COLUMN = "tool_contact"  # the simulator's ground truth at the tick: the tool touches something not the robot
SEED_COLUMN = "episode_seed"  # not observation.* names, so no policy reads them as inputs
EXTRA_FEATURES = {CONTACT_COLUMN: {"dtype": "bool", "shape": (1,), "names": None},
                  SEED_COLUMN: {"dtype": "int64", "shape": (1,), "names": None}}


@dataclass
class Episode:
    frames: list[dict] = field(default_factory=list)
    # robosuite's own criterion: Lift, the cube above the table + 4 cm, and Door, the hinge past 0.3 rad, at some
    # step (the script then sets the cube down again); Wipe, all dirt wiped by the end
    success: bool = False
    score: float = 0.0  # the best over the episode of: Lift, cube height gained (m); Door, hinge angle (rad); Wipe, fraction wiped
    contact_frames: int = 0


def script_rng(task: str, seed: int) -> np.random.Generator:
    """The script's draws: a function of (task, seed) only, the same for every arm of a scene."""
    return np.random.default_rng([TASKS.index(task), seed])


def _score(env, task: str, start: dict) -> float:
    if task == "Lift":
        return float(env.sim.data.body_xpos[env.cube_body_id][2] - start["cube_z"])
    if task == "Door":
        return float(env.sim.data.qpos[env.hinge_qpos_addr])
    return len(env.wiped_markers) / env.num_markers


def run_episode(robot: str, task: str, seed: int, camera: Camera, gripper_stroke_m: float) -> Episode:
    """Scene `seed` of `task` on `robot` in a fresh env, its frames rendered by `camera` (one per dataset)."""
    env = make_env(robot, task, seed)
    try:
        streams = Streams(env, camera)
        controller = env.robots[0].part_controllers["right"]
        rotvec = Rotation.from_matrix(controller.ref_ori_mat).as_rotvec()  # hold the reset's orientation
        start_pos = controller.ref_pos.copy()
        start = {"cube_z": float(env.sim.data.body_xpos[env.cube_body_id][2])} if task == "Lift" else {}
        waypoints = SCRIPTS[task](env, start_pos, script_rng(task, seed))
        targets = list(follow(start_pos, waypoints, CONTROL_HZ))
        targets += [targets[-1]] * (-len(targets) % STEPS_PER_FRAME)  # whole ticks: hold the last target
        fingers = env.action_dim == 7  # Wipe's head has no gripper command
        samples, images, grips, best, success = [streams.sample()], [streams.render()], [], -np.inf, False
        for i, (pos, grip) in enumerate(targets, start=1):
            env.step(np.concatenate([pos, rotvec, [grip]]) if fingers else np.concatenate([pos, rotvec]))
            samples.append(streams.sample())
            grips.append(grip)
            best = max(best, _score(env, task, start))
            success = success or (task != "Wipe" and bool(env._check_success()))  # Lift and Door: reached at any step
            if i % STEPS_PER_FRAME == 0 and i < len(targets):
                images.append(streams.render())
        episode = Episode(success=success or bool(env._check_success()), score=float(best))
    finally:
        env.close()
    text = f"{task}: {TASK_TEXT[task]}"
    for k, image in enumerate(images):
        i = k * STEPS_PER_FRAME
        s, window = samples[i], samples[i:i + STEPS_PER_FRAME]
        ee = np.zeros((kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM), np.float32)
        ee[: len(window)] = [np.concatenate([w["ft"], w["tcp"]]) for w in window]
        mask = np.zeros(kf.EE_WINDOW_ROWS, np.float32)
        mask[: len(window)] = 1
        dt = np.zeros(kf.EE_WINDOW_ROWS, np.float32)
        dt[: len(window)] = np.arange(len(window)) * 1000.0 / CONTROL_HZ
        command = gripper_stroke_m if grips[i] == OPEN or not fingers else 0.0
        action = np.concatenate([samples[i + STEPS_PER_FRAME]["q"], [command if fingers else 0.0]]).astype(np.float32)
        episode.frames.append({
            kf.IMAGE: image, kf.STATE: np.concatenate([s["q"], [s["width"]]]).astype(np.float32),
            kf.JOINT_VELOCITY: s["dq"], kf.TCP_POSE: s["tcp"], kf.FORCE_TORQUE: s["ft"],
            kf.EE_WINDOW: ee, kf.EE_WINDOW_MASK: mask, kf.EE_WINDOW_DT_MS: dt,
            kf.SOURCE_TIMESTAMP_MS: np.array([round(i * 1000 / CONTROL_HZ)], np.int64), kf.ACTION: action,
            CONTACT_COLUMN: np.array([s["contact"]]), SEED_COLUMN: np.array([seed], np.int64), "task": text})
        episode.contact_frames += int(s["contact"])
    return episode
