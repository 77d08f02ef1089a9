"""A Slurm launch that cannot start is refused in one line before anything is written: a `--cluster` value
of the wrong type or form (through the Python API as through the CLI), and a machine without `sbatch`.
Before, the feature cache's manifest and shard plan, the converter's partial folders and datatrove's logs
were written first, and datatrove's TypeError or a bare errno came after them."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

CACHE = "lerobot_kepler.training.cache.cli"


@pytest.fixture
def no_sbatch(monkeypatch, tmp_path):
    """PATH without sbatch: this interpreter's folder only (the tests call it by its full path anyway)."""
    path = str(Path(sys.executable).parent)
    if shutil.which("sbatch", path=path):
        pytest.skip(f"{path} holds sbatch")
    monkeypatch.setenv("PATH", path)


def _left(tmp_path: Path, *names: str) -> list[str]:
    return sorted(str(p.relative_to(tmp_path)) for name in names for p in tmp_path.glob(f"{name}*"))


@pytest.mark.parametrize("setting, message", [({"gpus_per_task": "one"}, "gpus_per_task must be an integer, got 'one'"),
                                              ({"cpus_per_task": 2.5}, "cpus_per_task must be an integer"),
                                              ({"time": "8h"}, "time must be a Slurm time limit")])
def test_a_bad_slurm_value_through_the_api_writes_no_manifest(converted_copy, tmp_path, setting, message):
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.training.cache.pipeline import run_cache_pipeline

    data = converted_copy(tmp_path) / "rh20t_cfg3"
    with pytest.raises(ValueError, match=f"--cluster: {message}") as err:
        run_cache_pipeline([data], tmp_path / "cache", KeplerEncoderConfig.tiny(), "slurm", tasks=2, partition="gpu", **setting)
    assert "\n" not in str(err.value)
    assert _left(tmp_path, "cache") == []  # neither the cache folder nor cache.datatrove_logs


def test_kepler_cache_without_sbatch_is_one_line_naming_it_and_leaves_nothing(main_of, converted_copy, tmp_path, refused, no_sbatch):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of(CACHE)("--dataset", data, "--cache", tmp_path / "cache", "--tiny", "--executor", "slurm",
                          "--cluster", '{"partition": "gpu", "gpus_per_task": 1}')
    refused(proc, "kepler-cache", "sbatch", "PATH", "--executor slurm")
    assert _left(tmp_path, "cache") == []


def test_the_cache_api_without_sbatch_leaves_nothing(converted_copy, tmp_path, no_sbatch):
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.training.cache.pipeline import run_cache_pipeline

    data = converted_copy(tmp_path) / "rh20t_cfg3"
    with pytest.raises(ValueError, match="sbatch"):
        run_cache_pipeline([data], tmp_path / "cache", KeplerEncoderConfig.tiny(), "slurm", partition="gpu")
    assert _left(tmp_path, "cache") == []


def test_the_converter_without_sbatch_leaves_nothing(rh20t_root, tmp_path, no_sbatch):
    from converters.rh20t.pipeline import run_pipeline

    with pytest.raises(ValueError, match="sbatch") as err:
        run_pipeline(rh20t_root, tmp_path / "out", 2, configs=[4], executor="slurm", partition="cpu")
    assert "\n" not in str(err.value)
    assert _left(tmp_path, "out") == []


def test_the_converter_cli_without_sbatch_is_one_line(rh20t_root, tmp_path, no_sbatch, capsys):
    from converters.rh20t.__main__ import main

    with pytest.raises(SystemExit):
        main(["--src", str(rh20t_root), "--out", str(tmp_path / "out"), "--configs", "4", "--executor", "slurm",
              "--shards", "2", "--cluster", '{"partition": "cpu"}'])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert "sbatch" in err[-1] and "Traceback" not in "\n".join(err)
    assert _left(tmp_path, "out") == []
