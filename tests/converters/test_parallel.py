"""Scale: `--workers N` (per-worker shards merged by aggregate_datasets) and the datatrove pipeline
(shard tasks + one merge task) give the single-worker datasets: same episode order, same values."""

from __future__ import annotations

import json

import pytest

from converters.rh20t.convert import convert
from converters.rh20t.pipeline import run_pipeline

CONFIGS = [3, 4]  # several convertible scenes and episodes each


@pytest.mark.slow
def test_workers_equal_single_worker(rh20t_root, converted_root, same_dataset, tmp_path):
    report = convert(rh20t_root, tmp_path / "out", configs=CONFIGS, workers=2)
    for cfg in CONFIGS:
        assert not (tmp_path / "out" / f".rh20t_cfg{cfg}.partial").exists()
        same_dataset(tmp_path / "out" / f"rh20t_cfg{cfg}", converted_root / f"rh20t_cfg{cfg}")
    clean = json.loads((converted_root / "conversion_report.json").read_text())
    assert report["scenes"] == [s for s in clean["scenes"] if s["cfg"] in CONFIGS]


@pytest.mark.slow
def test_datatrove_shards_and_merge_equal_single_worker(rh20t_root, converted_root, same_dataset, tmp_path):
    out = tmp_path / "out"
    run_pipeline(rh20t_root, out, tasks=3, configs=CONFIGS, executor="local", workers=1)
    for cfg in CONFIGS:
        same_dataset(out / f"rh20t_cfg{cfg}", converted_root / f"rh20t_cfg{cfg}")
    assert (out / "splits.csv").read_text() == "".join(
        line for line in (converted_root / "splits.csv").read_text().splitlines(keepends=True)
        if line.startswith(("cfg,", "3,", "4,")))


def test_executors_are_selectable(tmp_path):
    from datatrove.executor import LocalPipelineExecutor
    from datatrove.executor.slurm import SlurmPipelineExecutor

    from converters.rh20t.pipeline import ConvertShard, make_executor

    step = [ConvertShard(str(tmp_path))]
    assert isinstance(make_executor("local", step, 2, 1, tmp_path / "logs"), LocalPipelineExecutor)
    slurm = make_executor("slurm", step, 4, 2, tmp_path / "slurm", partition="cpu")
    assert isinstance(slurm, SlurmPipelineExecutor) and slurm.tasks == 4
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("dask", step, 1, 1, tmp_path / "x")


@pytest.mark.slow
def test_cli_executor_flag_runs_the_datatrove_pipeline(rh20t_root, converted_root, same_dataset, tmp_path, capsys):
    from converters.rh20t.__main__ import main

    out = tmp_path / "out"
    assert main(["--src", str(rh20t_root), "--out", str(out), "--configs", "4", "--executor", "local", "--shards", "2", "--workers", "2"]) == 0
    same_dataset(out / "rh20t_cfg4", converted_root / "rh20t_cfg4")
    assert len(list((out / ".datatrove_logs").glob("rh20t_cfg4_*_shards/completions/*"))) == 2


@pytest.mark.parametrize(("argv", "message"), [
    (["--shards", "2"], "--shards and --cluster go with --executor local|slurm|ray"),
    (["--executor", "slurm", "--cluster", '{"cpus_per_task": 4}'], "--cluster: the slurm executor needs a partition"),
    (["--executor", "local", "--cluster", '{"address": "auto"}'], "--cluster: ['address'] are no settings of the local executor"),
])
def test_cli_executor_flags_are_one_line_errors_before_any_work(argv, message, rh20t_root, tmp_path, capsys):
    from converters.rh20t.__main__ import main

    with pytest.raises(SystemExit):
        main(["--src", str(rh20t_root), "--out", str(tmp_path / "out"), *argv])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
