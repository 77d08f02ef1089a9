"""Ctrl-C (SIGINT) and SIGKILL at random points of training, caching, conversion and encoding: the tool
ends with one line and exit 130 (SIGINT), and the rerun of the same command gives what an uninterrupted
run gives.

SIGKILL-then-rerun is covered where it lives already: training (tests/training/test_trainer.py
test_resume_after_a_kill_reaches_the_same_weights), backbone pretraining (tests/pretraining/test_trainer.py),
conversion (tests/converters/test_resume.py) and encoding (tests/encode_dataset/test_cli.py); caching
gets its SIGKILL case here. The random point is drawn from a seeded generator (printed on failure), after
the first unit of work is on disk, so the interruption always lands mid-run.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys

import numpy as np
import pytest
from safetensors.torch import load_file

from lerobot_kepler.cli_args import INTERRUPTED_EXIT

pytestmark = pytest.mark.slow
SEED = 21
# Small batches and shards, so an interruption lands mid-run; the clean cache uses the same ones, so tokens
# match bit for bit (a batch's size can change its float results).
CACHE_OPTIONS = ("--tiny", "--batch-size", 2, "--shard-rows", 16)
ENV = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", PYTHONWARNINGS="ignore")


def _default_sigint() -> None:
    # A test run started in the background of a non-interactive shell inherits SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler: give the tool the disposition a terminal's job has.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(module: str, *args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", module, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env=ENV, preexec_fn=_default_sigint)


def _interrupt(proc: subprocess.Popen, sig: int) -> subprocess.CompletedProcess:
    """Signal the run as soon as its random point is on disk (a further random delay let fast machines finish
    first: the point itself is random)."""
    assert proc.poll() is None, "the run ended before it could be interrupted"
    os.killpg(proc.pid, sig)  # the whole group, as a terminal's Ctrl-C does
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _run(module: str, *args) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", module, *map(str, args)], capture_output=True, text=True, timeout=600, env=ENV)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _assert_interrupted(proc: subprocess.CompletedProcess, prog: str, *said) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == INTERRUPTED_EXIT, f"exit {proc.returncode}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert lines[-1].startswith(f"{prog}: interrupted; rerun the same command to resume"), lines[-1]
    for text in said:
        assert text in lines[-1], f"{text!r} not in {lines[-1]!r}"
    return lines[-1]


def _tokens(cache, name: str) -> np.ndarray:
    from lerobot_kepler.training.cache import open_dataset

    _, shards = open_dataset(cache, name)
    return np.concatenate([np.asarray(s) for s in shards])


def _done_rows(cache) -> int:
    return sum(int(np.load(p).sum()) for p in cache.glob("*/done-*.npy"))


@pytest.fixture(scope="module")
def two_datasets(converted_copy, tmp_path_factory):
    root = converted_copy(tmp_path_factory.mktemp("data"))
    return [root / "rh20t_cfg1", root / "rh20t_cfg3"]


@pytest.fixture(scope="module")
def clean_cache(two_datasets, tmp_path_factory):
    cache = tmp_path_factory.mktemp("clean") / "cache"
    _run("lerobot_kepler.training.cache.cli", "--dataset", *two_datasets, "--cache", cache, *CACHE_OPTIONS)
    return cache


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_caching_interrupted_then_rerun_equals_a_clean_cache(two_datasets, clean_cache, tmp_path, wait_for, sig):
    rng = random.Random(SEED + sig)
    cache = tmp_path / "cache"
    data = two_datasets[:1]  # one is enough here: the kill lands within its first 20 of ~60 rows
    args = ["--dataset", *data, "--cache", cache, *CACHE_OPTIONS]
    at = rng.randint(1, 20)
    proc = _start("lerobot_kepler.training.cache.cli", *args)
    assert wait_for(lambda: _done_rows(cache) >= at, proc), proc.communicate()[1][-3000:]
    result = _interrupt(proc, sig)
    if sig == signal.SIGINT:
        _assert_interrupted(result, "kepler-cache", "from row", str(cache))
    else:
        assert result.returncode == -signal.SIGKILL
    _run("lerobot_kepler.training.cache.cli", *args)  # the same command
    np.testing.assert_array_equal(_tokens(cache, data[0].name), _tokens(clean_cache, data[0].name), err_msg=f"kill at row {at}")


def test_training_interrupted_then_rerun_equals_an_uninterrupted_run(two_datasets, clean_cache, tmp_path, wait_for):
    from lerobot_kepler.engine.checkpoint import CHECKPOINT_DIR, STATE_FILE

    rng = random.Random(SEED)
    data = two_datasets[1]

    def args(out):
        return ["--dataset", data, "--out", out, "--cache", clean_cache, "--tiny", "--epochs", 12, "--batch-size", 16,
                "--checkpoint-every", 1, "--no-progress"]

    _run("lerobot_kepler.training.cli", *args(tmp_path / "reference"))  # a subprocess: the same thread count as the others
    out = tmp_path / "interrupted"
    state = out / CHECKPOINT_DIR / STATE_FILE
    at = rng.randint(1, 6)
    proc = _start("lerobot_kepler.training.cli", *args(out))
    assert wait_for(lambda: json.loads(state.read_text())["global_step"] >= at, proc), proc.communicate()[1][-3000:]
    result = _interrupt(proc, signal.SIGINT)
    line = _assert_interrupted(result, "kepler-train", "from epoch", str(out / CHECKPOINT_DIR))
    assert not (out / "pretrained_model").exists(), line
    json.loads(state.read_text())  # the checkpoint left behind is whole
    _run("lerobot_kepler.training.cli", *args(out))
    expected = load_file(str(tmp_path / "reference" / "pretrained_model" / "model.safetensors"))
    resumed = load_file(str(out / "pretrained_model" / "model.safetensors"))
    assert expected.keys() == resumed.keys()
    for key in expected:
        assert (expected[key] - resumed[key]).abs().max() <= 1e-6, f"{key} (interrupted at step >= {at})"


def test_conversion_interrupted_then_rerun_equals_a_clean_conversion(rh20t_root, converted_root, same_dataset, tmp_path, wait_for):
    # Two workers, the harder case: Ctrl-C reaches the pool's workers too; they leave it to the parent, which
    # stops them (one worker runs in the parent, interrupted like every other tool).
    out = tmp_path / "out"
    args = ["--src", rh20t_root, "--out", out, "--configs", 3, "--workers", 2]
    proc = _start("converters.rh20t", *args)
    assert wait_for(lambda: any((out / ".rh20t_cfg3.partial" / "shards").iterdir()), proc), proc.communicate()[1][-3000:]
    result = _interrupt(proc, signal.SIGINT)
    _assert_interrupted(result, "kepler-convert-rh20t", ".partial")
    assert not (out / "rh20t_cfg3").exists()  # a final name only ever holds a finished dataset
    _run("converters.rh20t", *args)
    same_dataset(out / "rh20t_cfg3", converted_root / "rh20t_cfg3")


def test_encoding_interrupted_then_rerun_equals_an_uninterrupted_encoding(two_datasets, tiny_encoder, tmp_path, wait_for):
    import pyarrow.parquet as pq

    rng = random.Random(SEED)
    data = two_datasets[1]

    def args(out):
        return ["--dataset", data, "--encoder", tiny_encoder, "--out", out, "--batch-size", 1]

    _run("lerobot_kepler.encode_dataset.cli", *args(tmp_path / "reference"))
    out = tmp_path / "interrupted"
    parts = tmp_path / f".{out.name}.kepler-encode" / "latents"
    at = rng.randint(1, 10)
    proc = _start("lerobot_kepler.encode_dataset.cli", *args(out))
    assert wait_for(lambda: len(list(parts.glob("part-*.safetensors"))) >= at, proc), proc.communicate()[1][-3000:]
    result = _interrupt(proc, signal.SIGINT)
    _assert_interrupted(result, "kepler-encode-dataset", "from row", "encoded so far")
    assert not out.exists()
    _run("lerobot_kepler.encode_dataset.cli", *args(out))

    def latents(root):
        table = pq.read_table(sorted((root / "data").glob("*/*.parquet"))[0])
        return np.stack(table.column("observation.environment_state").to_numpy(zero_copy_only=False))

    np.testing.assert_array_equal(latents(out), latents(tmp_path / "reference"))  # batches of 1 both: the same computation
