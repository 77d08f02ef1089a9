"""The MetaWorld recorder (converters.metaworld) on 2 expert episodes of reach-v3: the dataset loads in
LeRobot's reader, replaying its actions in a fresh env from the same seed succeeds again and reproduces
its frames bit for bit, its split is the one the Kepler tools use, and lerobot-doctor finds no FAIL."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from lerobot.datasets import LeRobotDataset

from converters.metaworld.__main__ import main
from converters.metaworld.record import SEED_COLUMN, SUCCESS_COLUMN
from lerobot_env_kepler.kepler_metaworld import SCENE_DIM, SCENE_NAMES, KeplerMetaworldEnv
from lerobot_kepler.data.datasets import hash_split, load_dataset
from lerobot_kepler.spec import features as kf

from .. import tolerances as tol
from .doctor import doctor_verdict, failing

TASK = "reach-v3"
SEED = 100
SIZE = 64


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("metaworld")
    assert main(["--task", TASK, "--episodes", "2", "--seed", str(SEED), "--out", str(out), "--size", str(SIZE),
                 "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def dataset(recorded) -> LeRobotDataset:
    return LeRobotDataset(f"local/{TASK}", root=recorded / TASK, video_backend="pyav")


def _episode(dataset, episode: int) -> list[dict]:
    return [dataset[i] for i in range(len(dataset)) if int(dataset.hf_dataset[i]["episode_index"]) == episode]


def _uint8(image: torch.Tensor) -> np.ndarray:
    return (image * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()


def test_dataset_loads_with_the_data_contract(dataset, recorded):
    assert dataset.meta.robot_type == "sawyer" and dataset.num_episodes == 2
    assert dataset.meta.video_keys == [kf.IMAGE]
    frame = dataset[0]
    assert tuple(frame[kf.IMAGE].shape) == (3, SIZE, SIZE)
    for key, shape in [(kf.STATE, (kf.STATE_DIM,)), (kf.JOINT_VELOCITY, (kf.MAX_JOINTS,)), (kf.TCP_POSE, (kf.TCP_DIM,)),
                       (kf.EE_WINDOW, (kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM)), (kf.ACTION, (4,))]:
        assert tuple(frame[key].shape) == shape, key
    # The simulated wrist F/T: the window holds the 5 physics steps (2.5 ms) of the tick before the frame (mask 1,
    # dt = sample time - frame time); reach-v3's hand touches nothing, so its wrench is zero. The TCP pose is a
    # unit quaternion.
    assert frame[kf.EE_WINDOW_MASK].tolist() == [1.0] * 5 + [0.0] * 8 and float(frame[kf.FORCE_TORQUE].abs().sum()) == 0
    assert frame[kf.EE_WINDOW_DT_MS][:5].tolist() == [-12.5, -10.0, -7.5, -5.0, -2.5]
    assert abs(float(frame[kf.TCP_POSE][3:].norm()) - 1) < 1e-4
    # The scene: object and goal positions with names in the schema, the second object (reach-v3 has one) absent.
    assert dataset.meta.features[kf.SCENE_STATE]["names"] == SCENE_NAMES and tuple(frame[kf.SCENE_STATE].shape) == (SCENE_DIM,)
    assert frame[kf.SCENE_STATE_MASK].tolist() == [1.0] * 7 + [0.0] * 7 + [1.0] * 3
    assert float(frame[kf.SCENE_STATE][-3:].abs().sum()) > 0  # the goal
    report = json.loads((recorded / "record_report.json").read_text())["tasks"][0]
    assert report["expert_attempts"] >= 2 and 0 < report["expert_success_rate"] <= 1
    assert report["kept_seeds"] == [int(_episode(dataset, e)[0][SEED_COLUMN]) for e in range(2)]
    for e in range(2):  # only successful episodes, ending at their first success
        flags = [bool(f[SUCCESS_COLUMN]) for f in _episode(dataset, e)]
        assert flags[-1] and not any(flags[:-1])


@pytest.mark.parametrize("episode", [0, 1])
def test_replaying_the_actions_from_the_seed_succeeds_again(dataset, episode):
    frames = _episode(dataset, episode)
    env = KeplerMetaworldEnv(TASK, size=SIZE)
    try:
        obs, _ = env.reset(seed=int(frames[0][SEED_COLUMN]))
        for i, frame in enumerate(frames):
            # Lossless video: the decoded frame is the rendered one; the state streams are the env's.
            np.testing.assert_array_equal(_uint8(frame[kf.IMAGE]), obs["pixels"]["primary"])
            np.testing.assert_allclose(frame[kf.STATE].numpy(), obs["agent_pos"], atol=0, rtol=tol.unit_roundoff(np.float32))  # stored as float32
            for key in (kf.FORCE_TORQUE, kf.EE_WINDOW, kf.EE_WINDOW_MASK, kf.EE_WINDOW_DT_MS, kf.SCENE_STATE,
                        kf.SCENE_STATE_MASK):  # float32 in the env already: stored exactly
                np.testing.assert_array_equal(frame[key].numpy(), obs[key.removeprefix("observation.")])
            obs, _, terminated, _, info = env.step(frame[kf.ACTION].numpy())
            assert info["is_success"] == (i == len(frames) - 1)
        assert terminated
    finally:
        env.close()


def test_split_is_the_one_the_kepler_tools_use(recorded):
    table = pd.read_csv(recorded / "splits.csv")
    assert sorted(table["split"]) == ["test", "train"]  # 2 seed groups: one on each side
    probe = load_dataset(recorded / TASK)  # the split kepler-train / kepler-pretrain-backbone apply
    assert probe.split_source == str(recorded / "splits.csv")  # read from the file, not recomputed
    held = {int(e): bool(h) for e, h in zip(probe.columns["episode_index"].ravel(), probe.held_out, strict=True)}
    assert {int(r.episode_index): r.split != "train" for r in table.itertuples()} == held
    # The file's seed groups are the bootstrap's clusters; and it is the hash split the tools apply without it.
    assert set(probe.group) == set(table["group_key"])
    _, hashed = hash_split(TASK, "episode_index", probe.columns["episode_index"].ravel())
    np.testing.assert_array_equal(hashed != "train", probe.held_out)
    np.testing.assert_array_equal(hashed == "val", probe.validation)


def test_lerobot_doctor_finds_no_fail(recorded):
    verdict = doctor_verdict(recorded / TASK)
    assert verdict["overall_severity"] in ("PASS", "WARN"), failing(verdict)


def test_unknown_task_is_one_clear_error(tmp_path, capsys):
    assert main(["--task", "no-such-task-v3", "--episodes", "1", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--task 'no-such-task-v3'" in err[0] and "reach-v3" in err[0]
