import json

import numpy as np
import pytest

from lerobot_kepler.spec import robots


def test_builtin_robot_ids_follow_the_paper():
    ids = {name: r.robot_id for name, r in robots.known_robots().items()}
    assert ids.items() >= {"flexiv": 0, "ur5": 1, "franka": 2, "kuka": 3}.items()


def test_ur5_masks_seventh_joint_and_all_velocities():
    mask = robots.get_robot("ur5").motor_mask()
    assert mask.shape == (8, 3)
    assert mask[:6, :2].all() and not mask[6].any() and not mask[:, 2].any()
    assert mask[7].tolist() == [True, False, False]  # gripper: width only


def test_franka_has_no_ee_stream_but_full_motor_grid():
    franka = robots.get_robot("franka")
    assert not franka.ee_allowed().any()
    assert franka.motor_mask()[:7].all()


def test_unknown_robot_names_the_fix():
    with pytest.raises(KeyError, match="schema file"):
        robots.get_robot("spot")


def test_register_robots_file(tmp_path):
    path = tmp_path / "my_robots.json"
    path.write_text(json.dumps({"so100": {"robot_id": 17, "dof": 5, "joint_velocity": False, "force_sensor": False}}))
    robots.register_robots_file(path)
    so100 = robots.get_robot("so100")
    assert so100.dof == 5 and np.array_equal(so100.motor_mask()[:, 0], [1, 1, 1, 1, 1, 0, 0, 1])


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"robot_id": 0, "dof": 6, "joint_velocity": False, "force_sensor": False}, "reuses robot_id 0"),
        ({"robot_id": 40, "dof": 9, "joint_velocity": False, "force_sensor": False}, "dof=9"),
        ({"robot_id": 41, "dof": 6}, "needs robot_id"),
    ],
)
def test_bad_schema_files_are_rejected_with_the_file_name(tmp_path, entry, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"newbot": entry}))
    with pytest.raises(ValueError, match=message) as err:
        robots.register_robots_file(path)
    assert "bad.json" in str(err.value)
