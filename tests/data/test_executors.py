"""The Ray executor's tasks must not fork their rank processes from the Ray worker (a fork can catch a gRPC
thread holding a lock: the rank blocks forever and Ray's pollers spin). Ray hands the executor to each task
by unpickling it in the worker, which switches the worker's start method to spawn before datatrove makes
its pool. The cluster runs themselves are tests/converters/test_ray.py."""

from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap

from lerobot_kepler.data.executors import SpawningRayExecutor


def test_unpickling_the_ray_executor_makes_the_process_spawn_its_children(tmp_path):
    executor = SpawningRayExecutor(pipeline=[], tasks=1, workers=1, logging_dir=str(tmp_path / "logs"))
    (tmp_path / "executor.pkl").write_bytes(pickle.dumps(executor))
    code = textwrap.dedent(f"""
        import pickle, multiprocess
        before = multiprocess.get_start_method()
        pickle.loads(open({str(tmp_path / "executor.pkl")!r}, "rb").read())  # as a Ray worker receives it
        print(before, multiprocess.get_start_method())
    """)
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert got[1] == "spawn" != got[0]  # the platform default (fork on Linux) is replaced
