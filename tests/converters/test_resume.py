"""Crash safety: a killed run, rerun, ends with the same datasets as a clean run; a half-written
dataset never carries a final name; a rerun of a finished conversion changes nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from converters.rh20t.convert import CONVERSION_META, convert

CONFIGS = [1, 4]


def _finished_names(out: Path) -> list[str]:
    return sorted(p.name for p in out.glob("rh20t_cfg*") if p.is_dir())


def _assert_complete_or_absent(out: Path) -> None:
    for folder in out.glob("rh20t_cfg*"):
        assert (folder / CONVERSION_META).is_file(), f"{folder} looks final but is incomplete"
        assert (folder / "meta/rh20t_episodes.parquet").is_file()


@pytest.mark.slow
def test_killed_run_resumes_to_the_clean_result(rh20t_root, converted_root, same_dataset, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    cmd = [sys.executable, "-m", "converters.rh20t", "--src", str(rh20t_root), "--out", str(out),
           "--configs", *map(str, CONFIGS)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        # Kill as soon as the first shard has started writing (its dataset folder exists, no marker).
        deadline = time.monotonic() + 240
        shard = out / ".rh20t_cfg1.partial/shards/shard-00000"
        while not (shard / "meta").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, "conversion finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    _assert_complete_or_absent(out)
    assert "rh20t_cfg4" not in _finished_names(out)
    assert (out / ".rh20t_cfg1.partial").is_dir()

    report = convert(rh20t_root, out, configs=CONFIGS)
    assert _finished_names(out) == ["rh20t_cfg1", "rh20t_cfg4"]
    assert not list(out.glob(".rh20t_cfg*.partial"))
    for cfg in CONFIGS:
        same_dataset(out / f"rh20t_cfg{cfg}", converted_root / f"rh20t_cfg{cfg}")
    clean = json.loads((converted_root / "conversion_report.json").read_text())
    assert report["scenes"] == [s for s in clean["scenes"] if s["cfg"] in CONFIGS]


def test_stale_partial_folders_are_discarded_and_finished_ones_kept(rh20t_root, converted_root, same_dataset, tmp_path):
    out = tmp_path / "out"
    junk = out / ".rh20t_cfg1.partial"
    (junk / "shards/shard-00000/data").mkdir(parents=True)
    (junk / "shards/shard-00000/data/half.parquet").write_bytes(b"PAR1 half written")
    (junk / "plan.json").write_text(json.dumps({"fingerprint": "from an older run"}))
    convert(rh20t_root, out, configs=[1])
    assert not junk.exists()
    same_dataset(out / "rh20t_cfg1", converted_root / "rh20t_cfg1")

    info = out / "rh20t_cfg1/meta/info.json"
    before = info.stat().st_mtime_ns
    again = convert(rh20t_root, out, configs=[1])  # finished and unchanged: kept as is
    assert info.stat().st_mtime_ns == before
    assert again["scenes"] == json.loads((out / "conversion_report.json").read_text())["scenes"]
