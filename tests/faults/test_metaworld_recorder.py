"""The MetaWorld recorder (`kepler-record-metaworld`) under hostile use: recordings into one folder
merge their splits and reports, another tool's split file is left alone, Ctrl-C is one line and the rerun
finishes the recording, bad options and names are refused before any work, in one line."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from converters.metaworld.__main__ import main
from lerobot_kepler.cli_args import INTERRUPTED_EXIT

PROG = "kepler-record-metaworld"
SIZE = "32"
ENV = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", PYTHONWARNINGS="ignore", MUJOCO_GL="egl")
REPO = Path(__file__).resolve().parents[2]


def _record(out: Path, *tasks: str, extra=()) -> int:
    argv = ["--task", *tasks]
    return main([*argv, "--episodes", "1", "--out", str(out), "--size", SIZE, "--no-progress", *extra])


def _one_error_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"{PROG}: error:"), err[0]
    return err[0]


@pytest.mark.slow
def test_two_recordings_into_one_folder_keep_both_tasks(tmp_path):
    from lerobot_kepler.data.datasets import load_dataset

    out = tmp_path / "D"
    assert _record(out, "reach-v3") == 0
    assert _record(out, "drawer-close-v3") == 0
    splits = pd.read_csv(out / "splits.csv")
    assert sorted(set(splits["dataset"])) == ["drawer-close-v3", "reach-v3"]
    report = json.loads((out / "record_report.json").read_text())
    assert sorted(t["task"] for t in report["tasks"]) == ["drawer-close-v3", "reach-v3"]
    assert sum(report["splits"].values()) == len(splits) == 2
    assert len(load_dataset(out / "reach-v3").held_out) > 0  # the first task's split is still read from the file
    reach = splits[splits["dataset"] == "reach-v3"]

    # --overwrite replaces that task's rows only; a rerun with the same settings keeps everything as it is.
    assert _record(out, "drawer-close-v3", extra=["--overwrite", "--seed", "3"]) == 0
    splits = pd.read_csv(out / "splits.csv")
    pd.testing.assert_frame_equal(splits[splits["dataset"] == "reach-v3"], reach)
    assert splits[splits["dataset"] == "drawer-close-v3"]["seed"].tolist() == [3]
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert _record(out, "reach-v3") == 0
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    assert not list(out.glob(".recording_*")) and not (out / ".kepler.lock").exists()


def test_a_finished_task_recorded_with_other_settings_is_refused_naming_them(tmp_path, capsys):
    out = tmp_path / "D"
    (out / "reach-v3").mkdir(parents=True)
    settings = {"episodes": 1, "seed": 0, "size": 32, "max_steps": 500, "max_attempts": 13}
    (out / "record_report.json").write_text(json.dumps({"tasks": [{"task": "reach-v3", "config": settings}]}))
    assert _record(out, "reach-v3", extra=["--seed", "5"]) == 2
    line = _one_error_line(capsys)
    assert str(out / "reach-v3") in line and "--seed 0 (now 5)" in line and "--overwrite" in line


def test_a_finished_task_recorded_without_the_scene_is_refused_naming_its_columns(tmp_path, capsys):
    from converters.metaworld.record import dataset_features
    from lerobot_kepler.spec import features as kf

    out = tmp_path / "D"
    (out / "reach-v3" / "meta").mkdir(parents=True)
    old = {k: v for k, v in dataset_features(int(SIZE)).items() if k not in (kf.SCENE_STATE, kf.SCENE_STATE_MASK)}
    (out / "reach-v3" / "meta" / "info.json").write_text(json.dumps({"features": old}, default=list))
    settings = {"episodes": 1, "seed": 0, "size": int(SIZE), "max_steps": 500, "max_attempts": 13}
    (out / "record_report.json").write_text(json.dumps({"tasks": [{"task": "reach-v3", "config": settings}]}))
    assert _record(out, "reach-v3") == 2  # the same settings: only the missing columns tell it apart
    line = _one_error_line(capsys)
    assert str(out / "reach-v3") in line and f"{kf.SCENE_STATE}, {kf.SCENE_STATE_MASK}" in line and "--overwrite" in line


def test_another_tools_split_file_is_left_alone(tmp_path, capsys):
    from converters.rh20t.splits import splits_table

    out = tmp_path / "rh20t_out"
    out.mkdir()
    splits_table([(3, 1, 1), (3, 2, 1)]).to_csv(out / "splits.csv", index=False)
    before = (out / "splits.csv").read_bytes()
    assert _record(out, "reach-v3") == 2
    line = _one_error_line(capsys)
    assert str(out / "splits.csv") in line and "another tool's split file" in line
    assert (out / "splits.csv").read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["splits.csv"]


def test_the_rh20t_converter_leaves_a_recorders_split_file_alone(main_of, refused, rh20t_root, tmp_path):
    from converters.metaworld.splits import splits_table

    out = tmp_path / "D"
    out.mkdir()
    splits_table("reach-v3", [0, 1]).to_csv(out / "splits.csv", index=False)
    before = (out / "splits.csv").read_bytes()
    proc = main_of("converters.rh20t.__main__")("--src", rh20t_root, "--out", out, "--configs", "3")
    refused(proc, "kepler-convert-rh20t", str(out / "splits.csv"), "another tool's split file")
    assert (out / "splits.csv").read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["splits.csv"]


def test_a_broken_report_is_named(tmp_path, capsys):
    out = tmp_path / "D"
    out.mkdir()
    (out / "record_report.json").write_text("")
    assert _record(out, "reach-v3") == 2
    assert str(out / "record_report.json") in _one_error_line(capsys)


@pytest.mark.parametrize("option, value", [("--episodes", "0"), ("--seed", "-1"), ("--size", "8"), ("--max-steps", "0"),
                                           ("--max-attempts", "0")])
def test_integer_options_are_range_checked_by_the_parser(tmp_path, capsys, option, value):
    argv = {"--task": "reach-v3", "--episodes": "1", "--out": str(tmp_path / "D"), option: value}
    with pytest.raises(SystemExit) as stop:
        main([a for kv in argv.items() for a in kv])
    assert stop.value.code == 2 and option in capsys.readouterr().err
    assert not (tmp_path / "D").exists()


def test_a_typo_gets_did_you_mean_not_the_whole_list(tmp_path, capsys):
    assert _record(tmp_path / "D", "drawer-clos-v3") == 2
    line = _one_error_line(capsys)
    assert "did you mean 'drawer-close-v3'" in line and "window-open-v3" not in line
    assert not (tmp_path / "D").exists()


def test_a_repeated_task_is_recorded_once():
    from converters.metaworld.record import RecordConfig

    assert RecordConfig(tasks=["reach-v3", "metaworld-reach-v3", "push-v3"], episodes=1, seed=0, out="x").tasks == \
        ["reach-v3", "push-v3"]


def _read_only_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() == 0:  # root writes through permission bits: mount a read-only file system there
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(folder)], capture_output=True).returncode:
            pytest.skip("cannot mount a read-only tmpfs here")
    else:
        folder.chmod(0o555)
    return folder


def test_a_read_only_out_is_one_line_naming_the_path(tmp_path, capsys):
    folder = _read_only_folder(tmp_path)
    try:
        assert _record(folder / "D", "reach-v3") == 2
        assert str(folder / "D") in _one_error_line(capsys)
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)
        folder.chmod(0o755)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # see tests/faults/test_interrupts.py


@pytest.mark.slow
def test_ctrl_c_is_one_line_and_the_rerun_finishes_the_recording(tmp_path):
    from lerobot.datasets import LeRobotDataset

    out = tmp_path / "D"
    argv = [sys.executable, "-m", "converters.metaworld", "--task", "reach-v3", "--episodes", "3", "--out", str(out),
            "--size", SIZE, "--no-progress"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=ENV, cwd=REPO, preexec_fn=_default_sigint)
    deadline = time.monotonic() + 300
    while not (out / "reach-v3" / "meta" / "info.json").is_file() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(random.Random(31).uniform(0, 1.0))  # a seeded random point inside the recording
    assert proc.poll() is None, "the recording ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == INTERRUPTED_EXIT, err[-3000:]
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith(f"{PROG}: interrupted; rerun"), err[-3000:]
    assert (out / ".recording_reach-v3").exists()

    done = subprocess.run(argv, capture_output=True, text=True, env=ENV, cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    entry = json.loads((out / "record_report.json").read_text())["tasks"]
    assert [t["task"] for t in entry] == ["reach-v3"] and entry[0]["episodes"] == 3
    dataset = LeRobotDataset("local/reach-v3", root=out / "reach-v3", video_backend="pyav")
    assert dataset.num_episodes == 3 and len(pd.read_csv(out / "splits.csv")) == 3
    assert not (out / ".recording_reach-v3").exists()
