"""kepler-encode-dataset's command line: one-line errors before any work, no finished output ever lost,
and a killed run that resumes where it stopped."""

from __future__ import annotations

import hashlib
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from lerobot_kepler.encode_dataset.cli import main

from .. import tolerances as tol

SHARD = "rh20t_cfg1"
ENV = "observation.environment_state"


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).digest() for p in sorted(root.rglob("*")) if p.is_file()}


def _error_line(capsys, argv) -> str:
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("kepler-encode-dataset: error: "), err
    return err


@pytest.fixture(scope="module")
def schemaless_root(franka_root, tmp_path_factory) -> Path:
    """The franka dataset relabelled as a robot type no schema declares."""
    root = tmp_path_factory.mktemp("koch") / "koch_pick"
    shutil.copytree(franka_root, root)
    info = json.loads((root / "meta" / "info.json").read_text())
    (root / "meta" / "info.json").write_text(json.dumps({**info, "robot_type": "koch"}))
    return root


@pytest.mark.parametrize("case, argv, names", [
    ("no dataset", ["--dataset", "{tmp}/nowhere"], ["--dataset", "nowhere", "meta/info.json"]),
    ("not a camera", ["--camera", "observation.state"], ["--camera observation.state", "float32"]),
    ("ambiguous camera", ["--dataset", "{two_cams}"], ["--camera", "observation.images.left", "observation.images.right"]),
    ("feature exists", ["--as", "observation.state"], ["--as observation.state", "--overwrite"]),
    ("not an observation", ["--as", "latent"], ["--as latent", "observation.*"]),
    ("missing encoder", ["--encoder", "{tmp}/no_encoder"], ["--encoder", "no_encoder"]),
    ("no robot schema", ["--dataset", "{koch}", "--latent", "z"], ["--latent z", "'koch'", "schema"]),
    ("out inside dataset", ["--out", "{franka}/encoded"], ["--out", "outside --dataset"]),
    ("out exists", ["--out", "{tmp}"], ["--out", "already exists", "--overwrite"]),
    ("batch size", ["--batch-size", "0"], ["--batch-size 0"]),
    ("shard rows", ["--shard-rows", "0"], ["--shard-rows 0"]),
    ("patch grid zero", ["--patch-grid", "0"], ["--patch-grid 0", "integer >= 1"]),
    ("patch grid negative", ["--patch-grid", "-2"], ["--patch-grid -2", "integer >= 1"]),
    ("patch grid not an integer", ["--patch-grid", "2.5"], ["--patch-grid 2.5", "integer >= 1"]),
    # the tiny encoder's backbone sees 64 px frames as 4 x 4 patches: checked once it is loaded, before any frame
    ("patch grid finer than the patches", ["--patch-grid", "5"], ["--patch-grid 5", "4x4", "--encoder"]),
])
def test_bad_arguments_are_one_line_errors_before_work(case, argv, names, franka_root, schemaless_root, encoder_dir, tmp_path, capsys):
    two_cams = tmp_path / "two_cams"
    (two_cams / "meta").mkdir(parents=True)
    video = {"dtype": "video", "shape": [8, 8, 3], "names": None}
    (two_cams / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0", "fps": 10, "robot_type": "franka",
        "features": {"observation.images.left": video, "observation.images.right": video}}))
    fill = {"tmp": tmp_path, "two_cams": two_cams, "koch": schemaless_root, "franka": franka_root}
    base = {"--dataset": franka_root, "--encoder": encoder_dir, "--out": tmp_path / "out"}
    given = dict(zip(argv[::2], [a.format(**fill) for a in argv[1::2]]))
    before = sorted(p.name for p in tmp_path.iterdir())
    err = _error_line(capsys, [x for k, v in {**base, **given}.items() for x in (k, v)])
    assert all(name in err for name in names), (case, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no work folder started


def test_rerun_without_overwrite_leaves_the_output_byte_identical(cfg1_encoded, converted_root, encoder_dir, capsys):
    before = _files(cfg1_encoded)
    _error_line(capsys, ["--dataset", converted_root / SHARD, "--encoder", encoder_dir, "--out", cfg1_encoded])
    assert _files(cfg1_encoded) == before


def _parts(workdir: Path) -> int:
    return len(list((workdir / "latents").glob("part-*.safetensors")))


# The first run SIGKILLs itself right after its 3rd latent part is on disk: a hard kill (no cleanup, no
# atexit) at a known point, so the test does not race a fast encoder on a busy machine.
KILL_AFTER_PARTS = 3
SELF_KILL = """
import os, signal, sys
from lerobot_kepler.encode_dataset import store
from lerobot_kepler.encode_dataset.cli import main
write = store.LatentStore.write
def write_then_die(self, *args, **kwargs):
    write(self, *args, **kwargs)
    if self._parts == {parts}:
        os.kill(os.getpid(), signal.SIGKILL)
store.LatentStore.write = write_then_die
sys.exit(main(sys.argv[1:]))
"""


def test_killed_run_resumes_and_matches_an_uninterrupted_one(converted_root, cfg1_encoded, encoder, encoder_dir, tmp_path):
    out = tmp_path / "resumed"
    workdir = tmp_path / f".{out.name}.kepler-encode"
    args = ["--dataset", str(converted_root / SHARD), "--encoder", str(encoder_dir), "--out", str(out), "--batch-size", "1"]
    first = subprocess.run([sys.executable, "-c", SELF_KILL.format(parts=KILL_AFTER_PARTS), *args], capture_output=True, timeout=300)
    assert first.returncode == -signal.SIGKILL, first.stderr[-2000:]
    rows = pq.read_metadata(next((converted_root / SHARD / "data").glob("*/*.parquet"))).num_rows
    assert _parts(workdir) == KILL_AFTER_PARTS and not out.exists()

    command = [str(Path(sys.executable).with_name("kepler-encode-dataset")), *args]
    second = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-2000:]
    assert f"resuming: {KILL_AFTER_PARTS} of {rows} rows already encoded" in second.stderr
    assert not workdir.exists()
    resumed = np.stack(pq.read_table(out / "data" / "chunk-000" / "file-000.parquet").column(ENV).to_numpy(zero_copy_only=False))
    reference = np.stack(pq.read_table(cfg1_encoded / "data" / "chunk-000" / "file-000.parquet").column(ENV).to_numpy(zero_copy_only=False))
    # batches of 1 against the reference's 32
    np.testing.assert_allclose(resumed, reference, rtol=0, atol=tol.encoder_outputs(np.abs(reference).max(), encoder))


def test_unfinished_run_with_other_arguments_is_not_mixed_in(converted_root, encoder_dir, tmp_path, capsys):
    out = tmp_path / "mixed"
    workdir = tmp_path / f".{out.name}.kepler-encode" / "latents"
    workdir.mkdir(parents=True)
    (workdir / "run.json").write_text(json.dumps({"latent": "z", "camera": "elsewhere"}))
    err = _error_line(capsys, ["--dataset", converted_root / SHARD, "--encoder", encoder_dir, "--out", out])
    assert "unfinished run" in err and "--overwrite" in err and not out.exists()


def test_an_unfinished_run_over_a_dataset_replaced_since_is_refused(converted_root, encoder_dir, tmp_path, capsys):
    """The run's record holds a digest of the source's files: the same arguments over a dataset whose files
    changed (here a data file rewritten with the same rows, uncompressed) give another record, which the store refuses like other arguments."""
    from lerobot_kepler.encode_dataset.plan import make_plan

    source = tmp_path / "source"
    shutil.copytree(converted_root / SHARD, source)
    out = tmp_path / "replaced"
    before = make_plan(source, str(encoder_dir), out).fingerprint()
    assert make_plan(source, str(encoder_dir), out).fingerprint() == before  # unchanged files: the run resumes
    data = next((source / "data").glob("*/*.parquet"))
    pq.write_table(pq.read_table(data), data, compression="none")
    after = make_plan(source, str(encoder_dir), out).fingerprint()
    assert {k for k in before if before[k] != after[k]} == {"source_sha256"}
    workdir = tmp_path / f".{out.name}.kepler-encode" / "latents"
    workdir.mkdir(parents=True)
    (workdir / "run.json").write_text(json.dumps(before))
    err = _error_line(capsys, ["--dataset", source, "--encoder", encoder_dir, "--out", out])
    assert "unfinished run" in err and "source_sha256" in err and not out.exists()
