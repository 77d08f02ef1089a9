"""What every writer of an output folder shares: one writer per folder, room on the disk, outputs outside inputs.

- `writer_lock(folder, prog)`: an advisory lock file `folder/.kepler.lock` (fcntl.flock, holding the
  writer's pid, host and tool) for as long as the `with` block runs. A second writer stops with a
  `FolderBusyError` naming the holder; readers never take it, so probing a run while it trains stays
  allowed. flock locks die with their process, so a lock file left by a killed writer is simply
  taken over (with a warning that names the dead holder).
- `check_space(folder, needed, what)`: a `NoSpaceError` naming the folder, the bytes needed and the
  bytes free, before a write whose size is known.
- `preallocate(path, size)`: reserves a file's blocks (`os.posix_fallocate`), so that a full disk fails
  there, naming the file, and never as SIGBUS inside a later write through a memory map.
- `naming(path)`: turns ENOSPC / EDQUOT inside the block into a `NoSpaceError` naming `path`.
- `refuse_inside(out, out_flag, inputs)`: a ValueError when an output folder is, or lies inside, an input.

Errors are ValueError / OSError subclasses, so `cli_args.run_cli` prints them as one `prog: error:` line.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import shutil
import socket
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

logger = logging.getLogger(__name__)

LOCK_FILE = ".kepler.lock"
RESUME = "free space (or use another folder) and rerun the same command to resume"
_HELD: dict[Path, list] = {}  # lock path -> [fd, depth]: a process re-entering its own lock (e.g. --cache == --out)


class FolderBusyError(ValueError):
    """Another live process holds the folder's writer lock."""


class NoSpaceError(OSError):
    """Not enough room on the disk for a write; the message names the file or folder."""


def _holder(fd: int) -> dict:
    os.lseek(fd, 0, os.SEEK_SET)
    try:
        return json.loads(os.read(fd, 4096) or b"{}")
    except ValueError:  # a writer killed between truncate and write leaves an empty or partial record
        return {}


def _describe(holder: dict) -> str:
    if not holder:
        return "another process"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(holder.get("since", 0)))
    return f"{holder.get('prog', 'a kepler tool')} (pid {holder.get('pid')} on {holder.get('host')}, since {since})"


def _acquire(folder: Path, prog: str) -> int:
    path = folder / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise FolderBusyError(f"{folder}: {_describe(holder)} is writing this folder (lock file {path}); "
                             "wait for it to finish or stop it, or use another folder") from None
        try:  # a releasing holder unlinks the file: the inode we locked must still be the one at `path`
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    previous = _holder(fd)
    if previous:
        logger.warning("WARNING: %s: taking over the lock of %s, which ended without releasing it (killed?)",
                       folder, _describe(previous))
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "prog": prog, "since": time.time()}).encode())
    return fd


@contextlib.contextmanager
def writer_lock(folder: str | os.PathLike, prog: str) -> Iterator[Path]:
    """Hold `folder`'s writer lock (creating the folder) for the block; see the module docstring."""
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = (folder / LOCK_FILE).resolve()
    if path in _HELD:
        _HELD[path][1] += 1
    else:
        _HELD[path] = [_acquire(folder, prog), 1]
    try:
        yield folder
    finally:
        _HELD[path][1] -= 1
        if not _HELD[path][1]:
            fd = _HELD.pop(path)[0]
            path.unlink(missing_ok=True)  # unlinked while still locked: see the inode check in _acquire
            os.close(fd)
            # a writer refused before writing leaves no trace (a finished one may have removed its folder itself)
            if created and folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()


def is_worker_process() -> bool:
    """A non-zero rank of a multi-process launch (torchrun / accelerate set RANK): rank 0 holds the locks."""
    return int(os.environ.get("RANK", "0") or 0) > 0


def main_writer_lock(folder, prog: str):
    """`writer_lock` on rank 0 of a multi-process launch (and in a plain run); nothing on the other ranks."""
    return contextlib.nullcontext(Path(folder)) if is_worker_process() else writer_lock(folder, prog)


def free_bytes(folder: str | os.PathLike) -> int:
    """Free bytes of the file system that holds `folder` (or would: its nearest existing ancestor)."""
    path = Path(folder).absolute()
    while not path.exists():
        path = path.parent
    return shutil.disk_usage(path).free


def check_space(folder: str | os.PathLike, needed: int, what: str) -> None:
    free = free_bytes(folder)
    if needed > free:
        raise NoSpaceError(f"{folder}: {what} needs {int(needed):,} bytes, the disk has {free:,} free; {RESUME}")


def _no_space(err: OSError) -> bool:
    return err.errno in (errno.ENOSPC, errno.EDQUOT)


@contextlib.contextmanager
def naming(path: str | os.PathLike) -> Iterator[None]:
    """A full disk inside the block becomes a NoSpaceError naming `path`."""
    try:
        yield
    except NoSpaceError:
        raise
    except OSError as err:
        if not _no_space(err):
            raise
        raise NoSpaceError(f"{path}: no space left on the device while writing it; {RESUME}") from err


def preallocate(path: str | os.PathLike, size: int) -> None:
    """Reserve the blocks of the first `size` bytes of the existing file `path` (idempotent). A file system
    that cannot reserve (EOPNOTSUPP) is left as it is: `check_space` has already compared the sizes."""
    if size <= 0:
        return
    with naming(path):
        fd = os.open(path, os.O_RDWR)
        try:
            os.posix_fallocate(fd, 0, size)
        except OSError as err:
            if err.errno not in (errno.EOPNOTSUPP, errno.ENOSYS):
                raise
        finally:
            os.close(fd)


def refuse_inside(out: str | os.PathLike, out_flag: str, inputs: dict[str, Iterable]) -> None:
    """inputs: {flag: paths}. ValueError when `out` is one of the paths or lies inside one."""
    resolved = Path(out).expanduser().resolve()
    for flag, paths in inputs.items():
        for given in paths:
            source = Path(given).expanduser().resolve()
            if resolved == source or source in resolved.parents:
                raise ValueError(f"{out_flag} {out}: lies inside {flag} {given}; write outputs outside the input tree")
