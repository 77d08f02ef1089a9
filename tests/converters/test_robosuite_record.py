"""The robosuite recorder (converters.robosuite) on 2 short Wipe episodes of the Panda: the dataset loads in
LeRobot's reader with every stream of the data contract, its 100 Hz wrist window is the documented one, its
zeroed F/T is contact physics (large at contact, near zero in free motion), its split is by scene and read by
the Kepler tools, lerobot-doctor finds no FAIL; each arm's robot schema is its MuJoCo model's; bad arguments
and a changed rerun are refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from converters.robosuite.__main__ import main
from converters.robosuite.episode import CONTACT_COLUMN, SEED_COLUMN
from lerobot_env_kepler.robosuite_sim import ROBOT_TYPE, ROBOTS, STEPS_PER_FRAME, UNLIMITED_JOINT_RAD, Streams, make_env
from converters.robosuite.splits import splits_table
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.spec import features as kf
from lerobot_kepler.spec.robots import get_robot

from .. import tolerances as tol
from .doctor import doctor_verdict, failing

ROBOT, TASK, NAME = "Panda", "Wipe", "panda_wipe"
SEED = 0  # scenes Wipe/seed0 and seed1: both train (record_report's splits); the split test covers both sides
SIZE = 32


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("robosuite")
    assert main(["--robot", ROBOT, "--task", TASK, "--episodes", "2", "--seed", str(SEED), "--out", str(out),
                 "--size", str(SIZE), "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def dataset(recorded):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(f"local/{NAME}", root=recorded / NAME, video_backend="pyav")


@pytest.fixture(scope="module")
def columns(dataset) -> dict[str, np.ndarray]:
    table = dataset.hf_dataset.with_format("numpy")[:]
    return {k: np.asarray(v) for k, v in table.items() if k != "task"}


def test_loads_in_lerobots_reader_with_every_stream(dataset, columns):
    assert dataset.meta.robot_type == ROBOT_TYPE[ROBOT] == "robosuite_panda" and dataset.num_episodes == 2
    assert dataset.fps == 10 and dataset.meta.video_keys == [kf.IMAGE]
    frame = dataset[0]
    assert tuple(frame[kf.IMAGE].shape) == (3, SIZE, SIZE)
    for key, shape in kf.PACKET_STREAM_SHAPES.items():
        assert tuple(frame[key].shape) == shape, key
    for key in (kf.STATE, kf.ACTION):
        assert tuple(frame[key].shape) == (kf.STATE_DIM,), key
    assert torch.isfinite(frame[kf.EE_WINDOW]).all()
    # TCP: a unit quaternion (w x y z, w >= 0); 6 roundings: the float32 cast, 4 squares summed, the root
    quat = columns[kf.TCP_POSE][:, 3:].astype(np.float64)
    assert np.abs(np.linalg.norm(quat, axis=1) - 1).max() <= tol.gamma(8, np.float32) and (quat[:, 0] >= 0).all()


def test_ee_window_holds_the_ticks_wrist_samples(columns):
    window, mask, dt = columns[kf.EE_WINDOW], columns[kf.EE_WINDOW_MASK], columns[kf.EE_WINDOW_DT_MS]
    assert window.shape[1:] == (kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM)
    filled = np.arange(kf.EE_WINDOW_ROWS) < STEPS_PER_FRAME  # 100 Hz samples in the 100 ms of a 10 Hz tick
    assert (mask == filled).all()
    assert (dt[:, filled] == np.arange(STEPS_PER_FRAME) * 10.0).all() and (dt[:, ~filled] == 0).all()
    assert (window[:, ~filled] == 0).all()
    # row 0 is the tick's own sample: the frame's F/T then TCP pose, the same float32 values
    np.testing.assert_array_equal(window[:, 0, : kf.FT_DIM], columns[kf.FORCE_TORQUE])
    np.testing.assert_array_equal(window[:, 0, kf.FT_DIM:], columns[kf.TCP_POSE])
    # rows differ within a tick: the window is sampled at the control rate, not the frame repeated
    assert (np.abs(np.diff(window[:, :STEPS_PER_FRAME, kf.FT_DIM:kf.FT_DIM + 3], axis=1)).sum(axis=(1, 2)) > 0).mean() > 0.5
    ts = columns[kf.SOURCE_TIMESTAMP_MS].ravel()
    episode = columns["episode_index"].ravel()
    assert (np.diff(ts)[np.diff(episode) == 0] == 100).all()


def test_force_torque_changes_at_contact(recorded, columns):
    """The zeroed F/T (the tool's static load removed, env_plugin/lerobot_env_kepler/robosuite_wrench.py) in free motion is the
    tool's inertial load m a only; the pose alone could change an unzeroed reading by at most the tool's weight
    m g (the weight vector turning with the wrist). So at contact (the simulator's own flag) the force must
    exceed the largest free-motion reading plus m g: no pose or inertia explains it. And in free motion the
    zeroing must hold: an unzeroed reading would be about m g in every frame, the zeroed one stays below m g / 2."""
    env = make_env(ROBOT, TASK, SEED)
    streams = Streams(env, None)
    weight = streams.sensor.mass * float(np.linalg.norm(env.sim.model.opt.gravity))
    env.close()
    norm = np.linalg.norm(columns[kf.FORCE_TORQUE][:, :3], axis=1)
    contact = columns[CONTACT_COLUMN].ravel().astype(bool)
    assert contact.sum() >= 10 and (~contact).sum() >= 10  # the press and wipe, and the reach and lift-off
    assert np.median(norm[contact]) > norm[~contact].max() + weight, (np.median(norm[contact]), norm[~contact].max(), weight)
    assert np.median(norm[~contact]) < weight / 2
    report = json.loads((recorded / "record_report.json").read_text())["datasets"][0]
    assert report["ft_norm"]["contact"]["frames"] == contact.sum()
    assert report["ft_norm"]["contact"]["median_N"] == pytest.approx(float(np.median(norm[contact])), rel=tol.unit_roundoff(np.float32))


def test_report_lists_every_seed_and_its_outcome(recorded, columns):
    report = json.loads((recorded / "record_report.json").read_text())
    entry = report["datasets"][0]
    assert [e["seed"] for e in entry["episodes"]] == [SEED, SEED + 1]
    assert entry["successes"] == sum(e["success"] for e in entry["episodes"])
    assert entry["frames"] == len(columns["index"]) and entry["frames_per_s"] > 0
    seeds = columns[SEED_COLUMN].ravel()
    assert sorted(set(seeds.tolist())) == [SEED, SEED + 1]
    for e in entry["episodes"]:  # Wipe's score: the fraction of dirt wiped
        assert 0 <= e["score"] <= 1 and e["frames"] == (seeds == e["seed"]).sum()


def test_split_is_by_scene_and_read_by_the_kepler_tools(recorded):
    table = pd.read_csv(recorded / "splits.csv")
    probe = load_dataset(recorded / NAME)
    assert probe.split_source == str(recorded / "splits.csv")
    held = {int(e): bool(h) for e, h in zip(probe.columns["episode_index"].ravel(), probe.held_out, strict=True)}
    assert {int(r.episode_index): r.split != "train" for r in table.itertuples()} == held
    assert {int(r.episode_index): r.split == "val" for r in table.itertuples()} == dict(
        zip(probe.columns["episode_index"].ravel().tolist(), probe.validation.tolist(), strict=True))
    assert set(probe.group) == set(table["group_key"])
    # Every arm's episode of a scene lands in the scene's split: a group never straddles train and test.
    seeds = list(range(40))
    rows = pd.concat([splits_table(f"{r.lower()}_{t.lower()}", r, t, seeds) for r in ROBOTS for t in ("Lift", "Wipe")])
    assert (rows.groupby("group_key")["split"].nunique() == 1).all()
    assert rows.groupby("group_key")["robot"].nunique().eq(len(ROBOTS)).all()
    assert set(rows["split"]) == {"train", "val", "test"}


def test_lerobot_doctor_finds_no_fail(recorded):
    verdict = doctor_verdict(recorded / NAME)
    assert verdict["overall_severity"] in ("PASS", "WARN"), failing(verdict)


@pytest.mark.parametrize("robot", ROBOTS)
def test_robot_schema_is_the_models(robot):
    """dof, joint limits and the F/T sensor of the schema are those of the loaded MuJoCo model."""
    env = make_env(robot, "Lift", 0)
    try:
        streams = Streams(env, None)
        model = streams.model
        limits = [tuple(model.jnt_range[j]) if model.jnt_limited[j] else (-UNLIMITED_JOINT_RAD, UNLIMITED_JOINT_RAD)
                  for j in streams.joints]
        assert streams.sensor.mass > 0  # the sensor exists and carries the tool
    finally:
        env.close()
    schema = get_robot(ROBOT_TYPE[robot])
    assert schema.dof == len(limits) and schema.force_sensor and schema.joint_velocity
    # the schema's limits are the model's written to 4 decimals
    np.testing.assert_allclose(schema.joint_limits_rad, limits, rtol=0, atol=tol.decimals(4))


@pytest.mark.parametrize(("args", "named"), [
    (["--robot", "Sawyer"], "--robot 'Sawyer'"),
    (["--task", "Stack"], "--task 'Stack'"),
    (["--episodes", "0"], "--episodes 0"),
    (["--episodes", "two"], "--episodes 'two'"),
    (["--minutes", "0"], "--minutes 0"),
    (["--minutes", "soon"], "--minutes 'soon'"),
])
def test_bad_arguments_are_one_line(tmp_path, capsys, args, named):
    base = {"--robot": "Panda", "--task": "Lift", "--episodes": "1"}
    base.update(dict(zip(args[::2], args[1::2], strict=True)))
    argv = [x for k, v in base.items() for x in (k, v)] + ["--out", str(tmp_path / "x")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and named in err[0], err
    assert not (tmp_path / "x").exists()  # refused before any work


def test_rerun_keeps_refuses_extends_and_resumes(recorded, columns, capsys, monkeypatch):
    """Same settings: kept. Other --size or fewer --episodes: refused in one line. --minutes spent: nothing
    started. A larger --episodes interrupted (Ctrl-C) in the middle of its checkpoint, then rerun: the dataset
    holds the recorded episodes unchanged plus the new seed, once, and reads in LeRobot's reader."""
    from lerobot.datasets import LeRobotDataset

    import converters.robosuite.episode as episode_module
    from converters.robosuite.record import backup
    from converters.recordings import mark

    report_path = recorded / "record_report.json"
    before = json.loads(report_path.read_text())["datasets"]
    common = ["--robot", ROBOT, "--task", TASK, "--seed", str(SEED), "--out", str(recorded), "--no-progress"]
    assert main([*common, "--episodes", "2", "--size", str(SIZE)]) == 0  # same settings: kept, not re-recorded
    assert main([*common, "--episodes", "4", "--size", str(SIZE), "--minutes", "1e-9"]) == 0  # spent: nothing started
    assert json.loads(report_path.read_text())["datasets"] == before
    capsys.readouterr()
    for argv, named in ((["--episodes", "2", "--size", str(SIZE + 16)], f"--size {SIZE} (now {SIZE + 16})"),
                        (["--episodes", "1", "--size", str(SIZE)], "already holds 2 episodes")):
        assert main([*common, *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--overwrite" in err[0] and named in err[0], err

    real = episode_module.run_episode

    def interrupted_at_seed_3(robot, task, seed, *args):
        if seed == SEED + 3:
            raise KeyboardInterrupt  # as Ctrl-C: seed 2 of the checkpoint (seeds 2, 3) is already appended
        return real(robot, task, seed, *args)

    monkeypatch.setattr(episode_module, "run_episode", interrupted_at_seed_3)
    assert main([*common, "--episodes", "4", "--size", str(SIZE)]) == 130
    assert mark(recorded, NAME).exists() and backup(recorded, NAME).is_dir()
    assert json.loads(report_path.read_text())["datasets"] == before  # the report still describes the backup
    monkeypatch.setattr(episode_module, "run_episode", real)
    capsys.readouterr()
    assert main([*common, "--episodes", "3", "--size", str(SIZE + 16)]) == 2  # resumed only with its own settings
    assert f"--size {SIZE} (now {SIZE + 16})" in capsys.readouterr().err and mark(recorded, NAME).exists()
    assert main([*common, "--episodes", "3", "--size", str(SIZE)]) == 0
    assert not mark(recorded, NAME).exists() and not backup(recorded, NAME).exists()

    grown = LeRobotDataset(f"local/{NAME}", root=recorded / NAME, video_backend="pyav")
    table = grown.hf_dataset.with_format("numpy")[:]
    seeds = np.asarray(table[SEED_COLUMN]).ravel()
    assert grown.num_episodes == 3 and sorted(set(seeds.tolist())) == [SEED, SEED + 1, SEED + 2]
    assert (np.asarray(table["episode_index"]).ravel() == np.repeat([0, 1, 2], np.bincount(seeds - SEED))).all()
    old = len(columns["index"])  # the two recorded episodes, bit for bit
    np.testing.assert_array_equal(np.asarray(table[kf.FORCE_TORQUE])[:old], columns[kf.FORCE_TORQUE])
    assert tuple(grown[len(grown) - 1][kf.IMAGE].shape) == (3, SIZE, SIZE)  # the appended video decodes
    entry = json.loads(report_path.read_text())["datasets"][0]
    assert [e["seed"] for e in entry["episodes"]] == [SEED, SEED + 1, SEED + 2] and len(entry["sessions"]) == 2
    assert entry["frames"] == len(seeds)
    assert pd.read_csv(recorded / "splits.csv")["seed"].tolist() == [SEED, SEED + 1, SEED + 2]
