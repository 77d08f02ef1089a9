"""Fixtures for the fault-injection suite (full disks, two writers, Ctrl-C and kills at random points).

Reused from the bad-input suite (tests/bad_inputs/conftest.py, loaded from its file so there is one
definition): `cli`, `main_of`, `refused`, `tree`, `converted_copy`. Added here:

- `capped(size)`: a real size-capped folder, a tmpfs of `size` bytes mounted on a fresh tmp folder
  (`regrow(folder, size)` remounts it bigger, as freeing space would); skipped where mounting is not
  permitted (not root), where test_space.py falls back to a simulated ENOSPC through the same code path.
- `holder(folder)`: another process holding `folder`'s writer lock (a real second writer) until the test ends.
- `tiny_encoder`: a saved untrained tiny Kepler encoder folder.
- `wait_for(condition, proc)`: polls until `condition()` holds (True) or `proc` ends (False).
- `same_dataset(a, b)`: tests/converters' equality of two conversions.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_bad = _load(HERE.parent / "bad_inputs" / "conftest.py", "bad_inputs_conftest")
cli, main_of, refused, tree, converted_copy = _bad.cli, _bad.main_of, _bad.refused, _bad.tree, _bad.converted_copy
assert_refused, digest, REPO = _bad.assert_refused, _bad.digest, _bad.REPO
_same_dataset = _load(HERE.parent / "converters" / "conftest.py", "converters_conftest").assert_same_dataset


def _mount(folder: Path, size: int, remount: bool = False) -> bool:
    options = f"{'remount,' if remount else ''}size={size}"
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)], capture_output=True).returncode == 0


@pytest.fixture
def capped(tmp_path):
    mounted = []

    def make(size: int) -> Path:
        folder = tmp_path / f"capped{len(mounted)}"
        folder.mkdir()
        if not _mount(folder, size):
            pytest.skip("cannot mount a tmpfs here (needs root); the simulated-ENOSPC tests cover this path")
        mounted.append(folder)
        return folder

    yield make
    for folder in mounted:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


@pytest.fixture
def regrow():
    def grow(folder: Path, size: int) -> None:
        assert _mount(folder, size, remount=True), f"cannot remount {folder}"

    return grow


HOLD = """
import sys, time
from lerobot_kepler.data.outputs import writer_lock
with writer_lock(sys.argv[1], "holder-test"):
    print("held", flush=True)
    time.sleep(600)
"""


@pytest.fixture
def holder():
    procs = []

    def hold(folder: Path) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], cwd=REPO, stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "held"
        procs.append(proc)
        return proc

    yield hold
    for proc in procs:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="session")
def tiny_encoder(tmp_path_factory) -> Path:
    from lerobot_kepler.model.modeling_kepler import KeplerEncoder
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

    return KeplerEncoder(KeplerEncoderConfig.tiny()).save_pretrained(tmp_path_factory.mktemp("encoder") / "pretrained_model")


def _wait_for(condition, proc: subprocess.Popen, timeout: float = 300) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if condition():
                return True
        except (OSError, ValueError):  # a file caught mid-write: look again
            pass
        time.sleep(0.05)
    return False


@pytest.fixture(scope="session")
def wait_for():
    return _wait_for


@pytest.fixture(scope="session")
def same_dataset():
    return _same_dataset
