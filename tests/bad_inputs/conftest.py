"""Fixtures for the bad-input suite: the CLIs run for real (subprocess), on shared small outputs.

- `cli(module, *args)`: runs `python -m module args` (OMP_NUM_THREADS=1, hub offline) -> CompletedProcess.
- `assert_refused(proc, prog, *names)`: exit status 2 (or `status`), the last stderr line is one
  `prog: error: ...` naming every `names`, and no traceback anywhere.
- `digest(path)`: {relative path: sha256} of a file tree, to show earlier outputs are byte-identical.
- `other_src`: a second small synthetic RH20T source (configs 1 and 3, other scenes than `rh20t_root`).
- `converted_copy(tmp)`: a fresh copy of `converted_root`'s rh20t_cfg1 + rh20t_cfg3 + splits.csv +
  conversion_report.json (copies, so a failing guard cannot damage the session's corpus).
- `trained_run`: one tiny `kepler-train` run (1 epoch) on the cfg3 copy: pretrained_model/,
  checkpoint/, train_log.jsonl. Tests that feed it bad input work on `trained_copy(tmp)`.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CLOSED_PORT_ENDPOINT = "http://127.0.0.1:9"  # discard port: nothing listens, so a hub call fails fast
KEPT = ("rh20t_cfg1", "rh20t_cfg3", "splits.csv", "conversion_report.json")


def _env(**extra) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", HF_ENDPOINT=CLOSED_PORT_ENDPOINT,
               HF_HUB_ETAG_TIMEOUT="2", HF_HUB_DOWNLOAD_TIMEOUT="2", PYTHONWARNINGS="ignore")
    env.update(extra)
    return env


@pytest.fixture(scope="session")
def cli():
    def run(module: str, *args, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", module, *map(str, args)], cwd=REPO, capture_output=True, text=True,
                              timeout=timeout, env=_env(**(env or {})))

    return run


def assert_refused(proc: subprocess.CompletedProcess, prog: str, *names, status: int = 2) -> str:
    """The refusal contract; returns the error line."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == status, f"exit {proc.returncode}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert lines and lines[-1].startswith(f"{prog}: error: "), proc.stderr[-3000:]
    for name in names:
        assert str(name) in lines[-1], f"{name!r} not in: {lines[-1]}"
    return lines[-1]


def digest(path: Path) -> dict[str, str]:
    path = Path(path)
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture(scope="session")
def other_src(tmp_path_factory) -> Path:
    from kepler_fixtures.rh20t_synth import generate_corpus

    root = tmp_path_factory.mktemp("other_src")
    generate_corpus(root, 7, configs=(1, 3), scenes_per_config=1, frames_per_scene=20, image_size=(64, 48),
                    human_per_config=0, progress=False)
    return root


@pytest.fixture(scope="session")
def converted_copy(converted_root):
    def copy(tmp: Path) -> Path:
        out = Path(tmp) / "converted"
        out.mkdir(parents=True)
        for name in KEPT:
            source = converted_root / name
            (shutil.copytree if source.is_dir() else shutil.copy2)(source, out / name)
        return out

    return copy


@pytest.fixture(scope="session")
def trained_run(cli, converted_copy, tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("trained")
    data = converted_copy(base)
    shutil.rmtree(data / "rh20t_cfg1")  # one dataset keeps the run small
    out = base / "run"
    proc = cli("lerobot_kepler.training.cli", "--dataset", data / "rh20t_cfg3", "--out", out, "--tiny", "--epochs", 1,
               "--batch-size", 32, "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "pretrained_model" / "model.safetensors").is_file()
    return out


@pytest.fixture(scope="session")
def trained_copy(trained_run):
    """trained_copy(tmp) -> a copy of the trained run (its feature cache included, so reruns skip caching)."""
    def copy(tmp: Path) -> Path:
        out = Path(tmp) / "run"
        shutil.copytree(trained_run, out)
        return out

    return copy


@pytest.fixture
def immutable():
    """immutable(folder): make `folder` unwritable even for root (chattr +i on ext4; chmod otherwise)."""
    made = []

    def freeze(folder: Path) -> Path:
        folder.chmod(0o555)
        if shutil.which("chattr"):
            subprocess.run(["chattr", "+i", str(folder)], capture_output=True)
        made.append(folder)
        probe = folder / ".probe"
        try:
            probe.touch()
        except OSError:
            return folder
        probe.unlink()
        pytest.skip(f"cannot make {folder} read-only here (root without chattr)")

    yield freeze
    for folder in made:
        if shutil.which("chattr"):
            subprocess.run(["chattr", "-i", str(folder)], capture_output=True)
        folder.chmod(0o755)


@pytest.fixture(scope="session")
def refused():
    return assert_refused


@pytest.fixture(scope="session")
def tree():
    return digest


@pytest.fixture(scope="session")
def closed_endpoint() -> str:
    return CLOSED_PORT_ENDPOINT


@pytest.fixture(scope="session")
def main_of():
    """main_of(module)(*args): the same CLI's `main(argv)` in this process (cheap, for the many argument
    cases), with its exit status and stderr as a CompletedProcess."""
    import contextlib
    import importlib
    import io

    def bind(module: str):
        main = importlib.import_module(module).main

        def run(*args) -> subprocess.CompletedProcess:
            err, out = io.StringIO(), io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                try:
                    status = main([str(a) for a in args])
                except SystemExit as exit_:
                    status = exit_.code
            return subprocess.CompletedProcess(args, status or 0, out.getvalue(), err.getvalue())

        return run

    return bind
