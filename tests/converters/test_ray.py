"""A real local Ray cluster (2 CPUs, started here): the converter and the feature cache run as datatrove Ray
pipelines and equal their local / one-process results."""

from __future__ import annotations

import pytest
import ray

from converters.rh20t.pipeline import run_pipeline
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.training.cache_pipeline import run_cache_pipeline

from ..conftest import SHARD_BATCH, SHARD_ROWS, SHARDED

TASK = {"cpus_per_task": 1, "mem_per_cpu_gb": 1}  # 2 tasks at once on the 2-CPU cluster


@pytest.fixture(scope="module")
def ray_cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.slow
def test_converter_on_ray_equals_the_single_worker_conversion(ray_cluster, rh20t_root, converted_root, same_dataset, tmp_path):
    run_pipeline(rh20t_root, tmp_path / "out", tasks=2, configs=[4], executor="ray", workers=2, **TASK)
    same_dataset(tmp_path / "out" / "rh20t_cfg4", converted_root / "rh20t_cfg4")


def test_cache_on_ray_equals_the_single_process_cache(ray_cluster, converted_root, single_process_cache, same_cache, tmp_path):
    run_cache_pipeline([converted_root / n for n in SHARDED], tmp_path / "cache", KeplerEncoderConfig.tiny(), "ray", tasks=2,
                       workers=2, batch_size=SHARD_BATCH, shard_rows=SHARD_ROWS, **TASK)
    same_cache(tmp_path / "cache", single_process_cache)
