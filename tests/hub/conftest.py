"""A locally served Hugging Face hub: an olah server (https://github.com/vtuber-plan/olah) over git repos.

olah is a real hub mirror: `huggingface_hub` talks to it with its ordinary HTTP protocol (HEAD/GET on
/<repo>/resolve/<revision>/<file>, /api/models/<repo>/revision/<rev>, tree listings). With
`offline = true` and a `mirrors-path`, it serves git repositories found at
<mirrors>/models/<org>/<name> and never contacts huggingface.co (the upstream is also pointed at a
closed loopback port, so nothing can leave the machine). Branches, tags and commit hashes work as
revisions. The server listens on 127.0.0.1 at a free port for the test session.

    def test_x(local_hub):
        commit = local_hub.publish(saved_folder, "kepler/tiny", tag="v1")
        KeplerEncoder.from_pretrained("kepler/tiny")          # downloads through olah

`local_hub` also points `huggingface_hub` (in this process: its import-time constants; in children:
HF_ENDPOINT) at the server, with a fresh download cache per test. olah serves downloads only;
`writable_hub` puts the hub's upload endpoints in front of it (writable_hub.py), for push_to_hub.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from .writable_hub import WritableHub

STARTUP_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
GIT_IDENTITY = ["-c", "user.name=kepler-tests", "-c", "user.email=kepler-tests@localhost"]


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _git(repo: Path, *args: str) -> str:
    done = subprocess.run(["git", *GIT_IDENTITY, *args], cwd=repo, capture_output=True, text=True, timeout=60)
    if done.returncode:
        raise RuntimeError(f"git {' '.join(args)} in {repo} failed: {(done.stderr or done.stdout).strip()}")
    return done.stdout.strip()


@dataclass
class LocalHub:
    endpoint: str
    mirrors: Path

    def publish(self, folder: str | Path, repo_id: str, tag: str | None = None, message: str = "upload") -> str:
        """Commit `folder`'s files as the new head of branch main of model repo `repo_id` (created on
        first use; earlier commits stay reachable by hash or tag). Returns the commit hash."""
        org, name = repo_id.split("/")
        repo = self.mirrors / "models" / org / name
        if not repo.exists():
            repo.mkdir(parents=True)
            _git(repo, "init", "-q", "-b", "main")
        for old in repo.iterdir():
            if old.name != ".git":
                shutil.rmtree(old) if old.is_dir() else old.unlink()
        shutil.copytree(folder, repo, dirs_exist_ok=True)
        # Empty the index first: copytree keeps mtimes, and a same-size file on a reused inode would
        # otherwise look unchanged to git's stat cache (two encoders saved within one second).
        _git(repo, "rm", "-rq", "--cached", "--ignore-unmatch", ".")
        _git(repo, "add", "-A")
        _git(repo, "commit", "-q", "-m", message)
        if tag:
            _git(repo, "tag", tag)
        return _git(repo, "rev-parse", "HEAD")


def _write_config(path: Path, port: int, mirrors: Path, cache: Path) -> None:
    netloc = f"127.0.0.1:{port}"
    path.write_text(
        "[basic]\n"
        'host = "127.0.0.1"\n'
        f"port = {port}\n"
        f'repos-path = "{cache}"\n'
        f'mirror-netloc = "{netloc}"\n'
        f'mirror-lfs-netloc = "{netloc}"\n'
        f'mirrors-path = ["{mirrors}"]\n'
        'hf-netloc = "127.0.0.1:9"\n'  # discard port: an upstream request could not leave the machine
        'hf-lfs-netloc = "127.0.0.1:9"\n'
        "metadata-cache-ttl = 0\n"  # re-resolve branches on every request: tests move main between calls
        "[accessibility]\n"
        "offline = true\n"
    )


def _wait_until_listening(process: subprocess.Popen, port: int, log: Path) -> None:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"olah exited with code {process.returncode}:\n{log.read_text()[-2000:]}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"olah did not listen on 127.0.0.1:{port} within {STARTUP_TIMEOUT_S:.0f} s:\n{log.read_text()[-2000:]}")


@pytest.fixture(scope="session")
def olah_server(tmp_path_factory):
    """The olah process for the session -> LocalHub(endpoint, mirrors)."""
    base = tmp_path_factory.mktemp("olah")
    mirrors, port = base / "mirrors", _free_loopback_port()
    mirrors.mkdir()
    config = base / "olah.toml"
    _write_config(config, port, mirrors, base / "cache")
    olah_cli = Path(sys.executable).with_name("olah-cli")
    log = base / "olah.out"
    with open(log, "w") as out:
        process = subprocess.Popen(
            [str(olah_cli), "-c", str(config), "--log-path", str(base / "logs")],
            cwd=base, stdout=out, stderr=subprocess.STDOUT,
        )
    try:
        _wait_until_listening(process, port, log)
        yield LocalHub(endpoint=f"http://127.0.0.1:{port}", mirrors=mirrors)
    finally:
        process.terminate()
        try:
            process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=STOP_TIMEOUT_S)


def _point_huggingface_hub_at(monkeypatch, endpoint: str) -> None:
    from huggingface_hub import constants

    monkeypatch.setenv("HF_ENDPOINT", endpoint)
    monkeypatch.setattr(constants, "ENDPOINT", endpoint)
    monkeypatch.setattr(constants, "HUGGINGFACE_CO_URL_TEMPLATE", endpoint + "/{repo_id}/resolve/{revision}/{filename}")


@pytest.fixture
def local_hub(olah_server, monkeypatch, tmp_path) -> LocalHub:
    """`olah_server`, with huggingface_hub pointed at it and an empty download cache for this test."""
    from huggingface_hub import constants

    cache = tmp_path / "hf-cache"
    _point_huggingface_hub_at(monkeypatch, olah_server.endpoint)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    return olah_server


@pytest.fixture
def writable_hub(local_hub, monkeypatch) -> WritableHub:
    """`local_hub` that also takes uploads (create_repo, upload_folder, push_to_hub): huggingface_hub is
    pointed at a `WritableHub` in front of olah, which commits into olah's mirrors and forwards the rest."""
    with WritableHub(local_hub.endpoint, local_hub.mirrors, _git) as hub:
        _point_huggingface_hub_at(monkeypatch, hub.endpoint)
        yield hub
