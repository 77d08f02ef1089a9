"""The seven RH20T hardware configurations and the scene-folder naming scheme.

RH20T-specific facts only (joint vector length, camera serials, sensor brand, gripper model), as
listed in the official API's `configs/configs.json`. What the
robot itself is (DOF, joint velocities, whether a F/T sensor exists) comes from the robot schema
`lerobot_kepler.spec.robots.get_robot(robot_type)`, so it is never stated twice.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass

from lerobot_kepler.spec.robots import RobotSchema, get_robot


@dataclass(frozen=True)
class RH20TConfig:
    cfg: int
    robot_type: str  # a name in lerobot_kepler/spec/schemas/robots.json
    joint_vector_length: int  # length of each joint.npy entry: 6 UR5, 14 Flexiv/Franka, 21 KUKA
    ft_sensor: str | None  # "dahuan" | "ati" | None (no wrist sensor: robot_ft is an internal estimate)
    gripper: str
    in_hand_serials: tuple[str, ...]
    hf_stream: bool  # False: high_freq_data.npy is absent or empty for every scene of this config

    @property
    def robot(self) -> RobotSchema:
        return get_robot(self.robot_type)

    @property
    def dof(self) -> int:
        return self.robot.dof

    @property
    def has_force_sensor(self) -> bool:
        return self.robot.force_sensor

    @property
    def joint_velocity_slice(self) -> slice | None:
        """Where joint velocities sit in a joint.npy vector (after the DOF positions), or None."""
        if not self.robot.joint_velocity or self.joint_vector_length < 2 * self.dof:
            return None
        return slice(self.dof, 2 * self.dof)


CONFIGS: dict[int, RH20TConfig] = {
    c.cfg: c
    for c in (
        RH20TConfig(1, "flexiv", 14, "dahuan", "Dahuan AG-95", ("043322070878",), True),
        RH20TConfig(2, "flexiv", 14, "dahuan", "Dahuan AG-95", ("104422070042",), True),
        RH20TConfig(3, "ur5", 6, "ati", "WSG-50", ("045322071843",), True),
        RH20TConfig(4, "ur5", 6, "ati", "Robotiq 2F-85", ("045322071843",), True),
        RH20TConfig(5, "franka", 14, None, "Franka", ("104422070042", "135122079702"), False),
        RH20TConfig(6, "kuka", 21, "ati", "Robotiq 2F-85", ("135122075425", "135122070361"), True),
        RH20TConfig(7, "kuka", 21, "ati", "Robotiq 2F-85", ("135122075425", "135122070361"), True),
    )
}

_CFG_IN_NAME = re.compile(r"cfg_(\d{4})")
# Human demonstrations end in `_human` (format doc) or `_human_<n>` (the paper counts 543 `_human_2` scenes).
SCENE_NAME = re.compile(r"^task_(\d{4})_user_(\d{4})_scene_(\d{4})_cfg_(\d{4})(_human(?:_\d+)?)?$")


def config_of_scene(folder_name: str) -> int:
    """The configuration number of a scene folder, from the `cfg_000N` substring (as the official API)."""
    name = str(folder_name).rstrip("/\\").replace("\\", "/").split("/")[-1]
    match = _CFG_IN_NAME.search(name)
    if match is None or int(match.group(1)) not in CONFIGS:
        raise ValueError(f"{folder_name}: no RH20T configuration (cfg_0001..cfg_0007) in the folder name")
    return int(match.group(1))


def scene_name(task: int, user: int, scene: int, cfg: int, human: bool = False) -> str:
    return f"task_{task:04d}_user_{user:04d}_scene_{scene:04d}_cfg_{cfg:04d}" + ("_human" if human else "")


def parse_scene_name(name: str) -> dict:
    """`task_TTTT_user_UUUU_scene_SSSS_cfg_CCCC[_human]` -> {task, user, scene, cfg, human}."""
    match = SCENE_NAME.match(str(name))
    if match is None:
        raise ValueError(f"{name}: not an RH20T scene folder name (task_TTTT_user_UUUU_scene_SSSS_cfg_CCCC[_human])")
    task, user, scene, cfg, human = match.groups()
    if int(cfg) not in CONFIGS:
        raise ValueError(f"{name}: unknown RH20T configuration {int(cfg)}")
    return {"task": int(task), "user": int(user), "scene": int(scene), "cfg": int(cfg), "human": human is not None}


def config_number(text: str) -> int:
    """argparse item type of --configs (space-separated numbers 1..7)."""
    try:
        cfg = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants numbers 1..7, got {text!r}") from None
    if not 1 <= cfg <= 7:
        raise argparse.ArgumentTypeError(f"wants numbers 1..7, got {text!r}")
    return cfg
