"""The Ray executor's actors run their ranks in their own process: datatrove's actor forks (or spawns) a
`multiprocess` pool inside the Ray worker, which hung the suite twice (a fork caught a gRPC lock; a spawned
pool's watcher thread spun at full CPU). Here the actor is called as the plain class Ray wraps, without a
cluster; the cluster runs themselves are tests/converters/test_ray.py."""

from __future__ import annotations

import os

from lerobot_kepler.data.executors import InProcessRankWorker, InProcessRayExecutor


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
