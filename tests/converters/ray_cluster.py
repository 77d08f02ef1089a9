"""A real local Ray cluster (2 CPUs, started here): the converter and the feature cache run as datatrove Ray
pipelines and equal their local / one-process results. Not collected by `make test` itself: test_ray.py runs
this file in a fresh pytest process (why is said there).

Ray's processes talk over Unix sockets, and some sandboxes block a call on those forever (gVisor with host
sockets: ray.init waits in a C recv that no Python signal breaks, so pytest's timeout cannot end it). So a child
process first starts the same cluster and places one task the way datatrove does, under a wall-clock limit: with
Ray's default temp folder, then with it on /dev/shm (a memory file system the sandbox serves itself, not a host
one). Where neither works, the Ray tests are skipped with the reason (`make test` prints it), instead of hanging
the suite."""

from __future__ import annotations

import os
import shutil
import sys
import textwrap
import time

import pytest
import ray

from converters.rh20t.pipeline import run_pipeline
from lerobot_kepler.data.executors import make_executor
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.training.cache.pipeline import run_cache_pipeline

from ..conftest import SHARD_BATCH, SHARD_ROWS, SHARDED
from .bounded import run_bounded

TASK = {"cpus_per_task": 1, "mem_per_cpu_gb": 1}  # 2 tasks at once on the 2-CPU cluster
# a fixed object store, so the cluster needs the same memory on any machine (the default takes 30% of RAM)
CLUSTER = {"num_cpus": 2, "object_store_memory": 256 * 2**20, "include_dashboard": False, "log_to_driver": False}
PROBE_SECONDS = 90

PROBE = textwrap.dedent(f"""
    import sys
    import ray
    from ray.util.placement_group import placement_group
    ray.init(**{CLUSTER!r}, **{{"_temp_dir": sys.argv[1]}} if sys.argv[1:] else {{}})
    group = placement_group([{{"CPU": {TASK["cpus_per_task"]}, "memory": {TASK["mem_per_cpu_gb"]} * 2**30}}])
    ray.get(group.ready(), timeout=60)
    assert ray.get(ray.remote(lambda: 41 + 1).remote(), timeout=60) == 42
    ray.shutdown()
""")


def ray_cannot_run_here(temp_dir: str | None) -> str | None:
    """Why a local Ray cluster (its files under temp_dir, None: Ray's default) cannot run a task on this machine
    within PROBE_SECONDS, or None if it can."""
    code, out = run_bounded([sys.executable, "-c", PROBE, *([temp_dir] if temp_dir else [])], PROBE_SECONDS)
    if code is None:
        return f"ray.init and one task did not finish within {PROBE_SECONDS} s"
    if code:
        return f"the probe exited {code}: {out.strip().splitlines()[-1] if out.strip() else 'no output'}"
    return None


@pytest.fixture(scope="module")
def ray_cluster():
    shm = f"/dev/shm/kepler-ray-{os.getpid()}"  # short: Ray's socket paths must fit in 107 bytes
    reasons = {}
    for temp_dir in (None, shm) if os.path.isdir("/dev/shm") else (None,):
        reasons[temp_dir or "default temp folder"] = reason = ray_cannot_run_here(temp_dir)
        if reason is None:
            break
    else:
        pytest.skip(f"no local Ray cluster runs on this machine ({reasons}), so the Ray executor is not tested here")
    ray.init(**CLUSTER, **({"_temp_dir": temp_dir} if temp_dir else {}))
    yield
    ray.shutdown()
    shutil.rmtree(shm, ignore_errors=True)


def test_converter_on_ray_with_the_default_request_equals_the_single_worker_conversion(ray_cluster, rh20t_root, converted_root,
                                                                                      same_dataset, tmp_path):
    """No cluster settings, as `--executor ray --shards 2` on a laptop: the request is sized to the 2-CPU node."""
    run_pipeline(rh20t_root, tmp_path / "out", tasks=2, configs=[4], executor="ray", workers=2)
    same_dataset(tmp_path / "out" / "rh20t_cfg4", converted_root / "rh20t_cfg4")


def test_a_request_no_node_can_meet_is_refused_at_once_naming_it_and_the_node(ray_cluster, tmp_path):
    start = time.monotonic()
    with pytest.raises(ValueError, match=r"asks for 8 CPUs .* no node of the Ray cluster has \(nodes: 2 CPUs / "):
        make_executor("ray", [], 2, 2, tmp_path / "logs", cpus_per_task=8)
    assert time.monotonic() - start < 30


def test_cache_on_ray_equals_the_single_process_cache(ray_cluster, converted_root, single_process_cache, same_cache, tmp_path):
    run_cache_pipeline([converted_root / n for n in SHARDED], tmp_path / "cache", KeplerEncoderConfig.tiny(), "ray", tasks=2,
                       workers=2, batch_size=SHARD_BATCH, shard_rows=SHARD_ROWS, **TASK)
    same_cache(tmp_path / "cache", single_process_cache)
