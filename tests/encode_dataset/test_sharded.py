"""kepler-encode-dataset under torchrun: 2 ranks split the rows' shards and write the one-process dataset."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from .. import tolerances as tol
from .conftest import SHARD

SHARD_ROWS = "16"  # rh20t_cfg1's 61 rows: 4 shards, 2 per rank
ENV_FEATURE = "observation.environment_state"


def _files(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_two_torchrun_ranks_write_the_one_process_dataset(converted_root, encoder, encoder_dir, cfg1_encoded, tmp_path):
    args = ["--dataset", str(converted_root / SHARD), "--encoder", str(encoder_dir), "--batch-size", "8", "--shard-rows", SHARD_ROWS]
    one_thread = dict(os.environ, OMP_NUM_THREADS="1")  # torchrun's per-rank default, for the reference too:
    # fp32 kernels may split their sums by thread count (with AVX2 kernels the last bits moved)
    cli = ["-m", "lerobot_kepler.encode_dataset.cli", *map(str, args)]
    single = subprocess.run([sys.executable, *cli, "--out", str(tmp_path / "single")], env=one_thread,
                            capture_output=True, text=True, timeout=300)
    assert single.returncode == 0, single.stderr[-4000:]
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                          *cli, "--out", str(tmp_path / "ranks")], env=one_thread, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-4000:]
    assert run.stdout.strip() == str(tmp_path / "ranks")  # printed once, by rank 0
    assert not (tmp_path / ".ranks.kepler-encode").exists()
    assert _files(tmp_path / "ranks") == _files(tmp_path / "single")  # every file, latents included, byte for byte
    # and the shard size changes the batches only: the latents stay those of the default run, up to the rounding
    # of kernels that sum in other orders for other batch sizes (a bf16 backbone's also rounds each stage)
    table = "data/chunk-000/file-000.parquet"
    got, default = (np.stack(pq.read_table(root / table).column(ENV_FEATURE).to_numpy(zero_copy_only=False))
                    for root in (tmp_path / "ranks", cfg1_encoded))
    np.testing.assert_allclose(got, default, rtol=0, atol=tol.encoder_outputs(np.abs(default).max(), encoder))
