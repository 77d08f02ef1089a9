"""The closed-loop study (`kepler-closed-loop`) under hostile use: a rerun into an --out made with other
settings refuses, naming the stage and what differs (old -> new), a damaged stage file is named, every
integer option is range-checked by the parser, and a wrong --device or an --out that is a file stop in
one line before any work."""

from __future__ import annotations

import json
import time
from dataclasses import replace

import pytest

from lerobot_kepler.closed_loop.cli import PROG, main

TASK = "reach-v3"


def _argv(out, *extra) -> list[str]:
    return ["--task", TASK, "--demos", "2", "--train-steps", "1", "--eval-episodes", "1", "--out", str(out), "--size", "32",
            "--policies", "act_state", "--tiny", "--no-progress", *extra]


def _one_error_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"{PROG}: error:"), err[0]
    return err[0]


def _config(out, **changes):
    from lerobot_kepler.closed_loop.cli import build_parser, study_config

    return replace(study_config(build_parser().parse_args(_argv(out))), **changes)  # checked again, as the CLI checks


def _finished_demos_stage(cfg) -> None:
    """The demos stage's DONE.json as a finished run of `cfg` leaves it."""
    from lerobot_kepler.closed_loop import stages

    folder = cfg.task_dir(TASK) / "demos"
    folder.mkdir(parents=True)
    stages.mark_done(folder, {"task": TASK, "tried": [{"seed": 0, "success": True, "steps": 40}]},
                     stages.settings(cfg, "demos"))


def test_a_rerun_with_other_settings_refuses_naming_the_stage_and_the_difference(tmp_path, capsys):
    _finished_demos_stage(_config(tmp_path))
    done = tmp_path / TASK / "demos" / "DONE.json"
    before = done.read_bytes()
    assert main(_argv(tmp_path, "--demos", "3")) != 0
    line = _one_error_line(capsys)
    assert "stage demos" in line and "demos 2 -> 3" in line and "--resume-anyway" in line
    assert done.read_bytes() == before and not (tmp_path / "results.json").exists()


def test_resume_anyway_reuses_the_stage_as_it_is(tmp_path):
    from lerobot_kepler.closed_loop import stages

    _finished_demos_stage(_config(tmp_path))
    folder = tmp_path / TASK / "demos"
    assert stages.reusable(folder, stages.settings(_config(tmp_path, demos=3), "demos"), resume_anyway=True)
    assert stages.reusable(folder, stages.settings(_config(tmp_path), "demos"))


def test_a_stage_made_on_the_cpu_is_not_reused_for_a_gpu_run(tmp_path):
    from lerobot_kepler.closed_loop import stages

    cpu, gpu = _config(tmp_path), _config(tmp_path, device="cuda")
    folder = tmp_path / TASK / "backbone"
    folder.mkdir(parents=True)
    stages.mark_done(folder, {"backbone": "tiny"}, stages.settings(cpu, "backbone"))
    with pytest.raises(ValueError, match="device cpu -> cuda"):
        stages.reusable(folder, stages.settings(gpu, "backbone"))
    for stage, policy in [("backbone", None), ("encoder", None), ("data_z_v", None), ("train", "act_state"),
                          ("train", "act_z_v"), ("eval", "kepler_plugin")]:
        assert stages.settings(gpu, stage, policy)["device"] == "cuda", (stage, policy)


@pytest.mark.parametrize("content", ["", "{not json", "[1, 2]"])
def test_an_empty_or_broken_stage_file_is_named(tmp_path, capsys, content):
    folder = tmp_path / TASK / "demos"
    folder.mkdir(parents=True)
    (folder / "DONE.json").write_text(content)
    assert main(_argv(tmp_path)) != 0
    assert str(folder / "DONE.json") in _one_error_line(capsys)


@pytest.mark.parametrize("option, value", [("--demos", "1"), ("--train-steps", "0"), ("--eval-episodes", "0"),
                                           ("--size", "8"), ("--episode-length", "0"), ("--batch-size", "0"),
                                           ("--eval-batch-size", "0"), ("--backbone-epochs", "0"),
                                           ("--encoder-epochs", "0"), ("--eval-seed", "-1")])
def test_integer_options_are_range_checked_by_the_parser(tmp_path, capsys, option, value):
    with pytest.raises(SystemExit) as stop:
        main(_argv(tmp_path / "out", option, value))
    assert stop.value.code == 2 and f"argument {option}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_out_that_is_a_file_is_one_line_naming_it(tmp_path, capsys):
    out = tmp_path / "results"
    out.write_text("not a folder")
    assert main(_argv(out)) == 2
    assert str(out) in _one_error_line(capsys)


def test_cuda_on_a_machine_without_a_gpu_stops_before_any_stage(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA GPU")
    start = time.perf_counter()
    assert main(_argv(tmp_path / "out", "--device", "cuda")) == 2
    assert "--device cuda" in _one_error_line(capsys)
    assert not (tmp_path / "out").exists() and time.perf_counter() - start < 30


def test_the_stage_settings_are_written_beside_the_stage_record(tmp_path):
    from lerobot_kepler.closed_loop import stages

    cfg = _config(tmp_path)
    _finished_demos_stage(cfg)
    raw = json.loads((tmp_path / TASK / "demos" / "DONE.json").read_text())
    assert raw["settings"] == {"demos": 2, "demo_seed": 0, "size": 32}
    assert "settings" not in stages.read_done(tmp_path / TASK / "demos")  # the results read the record alone
