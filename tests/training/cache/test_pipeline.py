"""The sharded backbone pass as datatrove tasks: the local executor equals one process; Slurm is built and
its batch script rendered only (no scheduler here). The Ray run is tests/converters/test_ray.py."""

from __future__ import annotations

import pytest

from lerobot_kepler.data.executors import make_executor
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.training.cache import cli as cache_cli
from lerobot_kepler.training.cache.pipeline import CacheShards, logs_folder, run_cache_pipeline

from ...conftest import SHARD_BATCH, SHARD_ROWS, SHARDED


def test_two_local_datatrove_tasks_write_the_single_process_cache(converted_root, single_process_cache, same_cache, tmp_path):
    cache = tmp_path / "cache"
    run_cache_pipeline([converted_root / n for n in SHARDED], cache, KeplerEncoderConfig.tiny(), "local", tasks=2, workers=2,
                       batch_size=SHARD_BATCH, shard_rows=SHARD_ROWS)
    same_cache(cache, single_process_cache)
    assert sorted(p.name for p in (logs_folder(cache) / "shards" / "completions").iterdir()) == ["00000", "00001"]


def test_slurm_is_built_with_the_cluster_settings(tmp_path):
    step = [CacheShards(tmp_path / "cache", [], KeplerEncoderConfig.tiny().to_dict(), 8)]
    slurm = make_executor("slurm", step, 16, 4, tmp_path / "logs", partition="gpu", gpus_per_task=1, time="02:00:00")
    script = slurm.get_launch_file_contents(slurm.get_sbatch_args(), "srun python -m run")
    assert slurm.tasks == 16 and slurm.workers == 4
    assert all(line in script for line in ("#SBATCH --partition=gpu", "#SBATCH --gpus=1", "#SBATCH --time=02:00:00"))


@pytest.mark.parametrize(("argv", "message"), [
    (["--shards", "2"], "--shards and --cluster go with --executor local|slurm|ray"),
    (["--executor", "slurm"], "--cluster: the slurm executor needs a partition"),
    (["--executor", "ray", "--cluster", '{"partitio": "gpu"}'], "--cluster: ['partitio'] are no settings of the ray executor"),
])
def test_executor_flags_are_one_line_errors_before_any_work(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit):
        cache_cli.main(["--dataset", str(tmp_path / "data"), "--cache", str(tmp_path / "cache"), *argv])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "cache").exists()
