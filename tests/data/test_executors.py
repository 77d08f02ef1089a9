"""The Ray executor's actors run their ranks in their own process: datatrove's actor forks (or spawns) a
`multiprocess` pool inside the Ray worker, which hung the suite twice (a fork caught a gRPC lock; a spawned
pool's watcher thread spun at full CPU). Here the actor is called as the plain class Ray wraps, without a
cluster; the cluster runs themselves are tests/converters/test_ray.py. The per-task request is sized to the
cluster's nodes, and `--cluster` values are checked before anything starts."""

from __future__ import annotations

import os
import re

import pytest

from lerobot_kepler.data.executors import check_cluster, ray_request
from lerobot_kepler.data.ray_executor import InProcessRankWorker, InProcessRayExecutor


def test_the_ray_actor_runs_each_rank_in_its_own_process_and_marks_it_done(tmp_path, monkeypatch):
    for name in ("RAY_NODELIST", "RAY_NODEID"):  # the actor sets them in its process: monkeypatch restores them
        monkeypatch.setenv(name, "")
    def record_pid(data, rank: int = 0, world_size: int = 1):
        (tmp_path / f"rank{rank}.pid").write_text(str(os.getpid()))
        yield from ()

    executor = InProcessRayExecutor(pipeline=[record_pid], tasks=2, workers=1, logging_dir=str(tmp_path / "logs"))
    InProcessRankWorker().run_for_rank(executor, ranks=[0, 1], node_ips=["127.0.0.1"], node_idx=0)
    assert [int((tmp_path / f"rank{r}.pid").read_text()) for r in (0, 1)] == [os.getpid()] * 2  # no pool process
    assert executor.get_incomplete_ranks(range(2)) == []  # datatrove's completion markers, as its own actor writes
    assert (os.environ["RAY_NODELIST"], os.environ["RAY_NODEID"]) == ("127.0.0.1", "0")


GIB = 2**30
LAPTOP = {"CPU": 2.0, "memory": 16.4 * GIB}  # Ray's resources of a 2-core, 24 GiB machine's local cluster


def test_rays_default_request_fits_the_largest_node_and_stays_at_datatroves_defaults_on_big_ones():
    assert ray_request({}, [LAPTOP]) == {"cpus_per_task": 2, "mem_per_cpu_gb": 4}
    assert ray_request({}, [{"CPU": 2.0, "memory": 5 * GIB}]) == {"cpus_per_task": 2, "mem_per_cpu_gb": 2.5}
    assert ray_request({}, [LAPTOP, {"CPU": 64.0, "memory": 512 * GIB}]) == {"cpus_per_task": 4, "mem_per_cpu_gb": 4}
    assert ray_request({"cpus_per_task": 1}, [LAPTOP]) == {"cpus_per_task": 1, "mem_per_cpu_gb": 4}


def test_a_ray_request_no_node_can_meet_is_refused_in_one_line_naming_request_and_nodes():
    for cluster, asked in (({"cpus_per_task": 4}, "4 CPUs and 16 GiB"), ({"cpus_per_task": 2, "mem_per_cpu_gb": 16}, "2 CPUs and 32 GiB"),
                           ({"gpus_per_task": 1}, "and 1 GPUs")):
        with pytest.raises(ValueError, match="no node") as err:
            ray_request(cluster, [LAPTOP])
        assert "\n" not in str(err.value) and asked in str(err.value) and "2 CPUs / 16.4 GiB" in str(err.value), str(err.value)


@pytest.mark.parametrize("setting, message", [({"gpus_per_task": "one"}, "gpus_per_task must be an integer, got 'one'"),
                                              ({"cpus_per_task": 0}, "cpus_per_task must be >= 1"),
                                              ({"cpus_per_task": True}, "cpus_per_task must be an integer"),
                                              ({"mem_per_cpu_gb": "4G"}, "mem_per_cpu_gb must be a number"),
                                              ({"address": 6379}, "address must be a string")])
def test_cluster_values_are_type_checked_before_anything_starts(setting, message):
    with pytest.raises(ValueError, match=re.escape(f"--cluster: {message}")):
        check_cluster("ray", setting)
    assert check_cluster("slurm", {"partition": "cpu", "mem_per_cpu_gb": 2.5, "cpus_per_task": 8}) is not None


@pytest.mark.parametrize("time", ["90", "30:00", "08:00:00", "2-12", "1-12:00", "1-12:00:00", "UNLIMITED"])
def test_slurm_time_limits_in_sbatchs_formats_are_accepted(time):
    assert check_cluster("slurm", {"partition": "cpu", "time": time})["time"] == time


@pytest.mark.parametrize("time", ["8h", "08:00:00 ", "1d", "-5", ""])
def test_a_slurm_time_sbatch_cannot_read_is_refused_in_one_line(time):
    with pytest.raises(ValueError, match=re.escape("--cluster: time must be a Slurm time limit") + ".*" + re.escape(repr(time))):
        check_cluster("slurm", {"partition": "cpu", "time": time})


def test_a_fractional_slurm_memory_is_written_in_megabytes(tmp_path):
    from lerobot_kepler.data.executors import make_executor

    whole = make_executor("slurm", [], 2, 1, tmp_path / "a", partition="cpu", mem_per_cpu_gb=3).get_sbatch_args()
    half = make_executor("slurm", [], 2, 1, tmp_path / "b", partition="cpu", mem_per_cpu_gb=2.5).get_sbatch_args()
    assert whole["mem-per-cpu"] == "3G" and half["mem-per-cpu"] == "2560M"  # sbatch reads no "2.5G"
