"""Run a command under a wall-clock limit and leave none of its processes behind, Ray's included.

Ray starts its daemons and workers in sessions of their own, so killing the command's process group misses
them, and one that lives on keeps the command's output pipe open: a `communicate()` after the kill then waits
forever, and a spinning Ray worker holds CI's own pipe open past its limit. So the output goes to a file, and
when the command ends, however it ends, its process tree is killed, with every process that carries the marker
put into the command's environment (Ray's processes inherit it; those that outlived their parent are no longer
in the tree). The tree is needed too: Ray's agents rename themselves over their environment (setproctitle)."""

from __future__ import annotations

import os
import subprocess
import tempfile
import uuid

import psutil

MARKER = "KEPLER_BOUNDED_RUN"


def _started_under(pid: int, token: str) -> list[psutil.Process]:
    """Process `pid`, its descendants, and the processes whose environment holds the marker `token`."""
    found = {}
    for proc in psutil.process_iter():
        try:
            if proc.pid == pid or proc.environ().get(MARKER) == token:
                found[proc.pid] = proc
                found.update((child.pid, child) for child in proc.children(recursive=True))
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            pass
    return list(found.values())


def run_bounded(cmd: list[str], limit_s: float, **popen) -> tuple[int | None, str]:
    """(exit code, or None when `cmd` ran past `limit_s`; its stdout and stderr), every process it started
    ended either way."""
    token = uuid.uuid4().hex
    env = {**popen.pop("env", os.environ), MARKER: token}
    with tempfile.TemporaryFile("w+") as out:
        child = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, text=True,
                                 env=env, **popen)
        try:
            code = child.wait(timeout=limit_s)
        except subprocess.TimeoutExpired:
            code = None
        finally:
            for _ in range(2):  # again for any process started while the first ones were being killed
                leftover = [proc for proc in _started_under(child.pid, token) if proc.pid != os.getpid()]
                for proc in leftover:
                    try:
                        proc.kill()
                    except psutil.NoSuchProcess:
                        pass
                psutil.wait_procs(leftover, timeout=30)
            child.wait()
        out.seek(0)
        return code, out.read()
