"""The sharded backbone pass: torchrun ranks, a killed rank, tasks run one by one, token dtypes.

Every split run must write the one-process cache byte for byte (`same_cache`)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
import pytest

from lerobot_kepler.data.shards import owned_shards
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.training.cache import bytes_per_frame, cache_features, open_dataset, read_manifest
from lerobot_kepler.training.cache.manifest import backbone_identity
from lerobot_kepler.training.cache.steps import cache_shards, finalize_cache, prepare_cache, token_shape
from lerobot_kepler.training.cache.token_shards import TOKEN_DTYPES
from lerobot_kepler.training.data import CachedRows

from ... import tolerances as tol
from ...conftest import SHARD_BATCH, SHARD_ROWS, SHARDED

ROWS = 85 + 53  # the SHARDED datasets' rows
ENV = dict(os.environ, OMP_NUM_THREADS="1")


def _torchrun(converted_root: Path, cache: Path) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
            "-m", "lerobot_kepler.training.cache.cli", "--dataset", *[str(converted_root / n) for n in SHARDED],
            "--cache", str(cache), "--tiny", "--shard-rows", str(SHARD_ROWS), "--batch-size", str(SHARD_BATCH)]


def _done_rows(cache: Path) -> int:
    total = 0
    for path in cache.glob("*/done-*.npy"):
        try:
            total += int(np.load(path, mmap_mode="r").sum())
        except (ValueError, OSError):  # a flags file whose header is being written right now
            pass
    return total


def _worker(launcher: subprocess.Popen, rank: int) -> int | None:
    """The pid of torchrun's worker process of `rank` (its environment says RANK=<rank>)."""
    children = Path(f"/proc/{launcher.pid}/task/{launcher.pid}/children").read_text().split()
    for pid in children:
        try:
            if f"RANK={rank}".encode() in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0"):
                return int(pid)
        except OSError:
            continue
    return None


def test_owned_shards_are_disjoint_and_cover_every_shard():
    owned = [list(owned_shards(10, r, 3)) for r in range(3)]
    assert sorted(sum(owned, [])) == list(range(10)) and [len(o) for o in owned] == [4, 3, 3]
    with pytest.raises(ValueError, match="task rank 3 is not one of the 3 tasks"):
        owned_shards(10, 3, 3)


def test_two_torchrun_ranks_write_the_single_process_cache(converted_root, single_process_cache, same_cache, tmp_path):
    run = subprocess.run(_torchrun(converted_root, tmp_path / "cache"), env=ENV, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-4000:]
    written = {int(r): int(n) for r, n in re.findall(r"task (\d) of 2 wrote (\d+) rows", run.stderr)}
    assert sorted(written) == [0, 1] and min(written.values()) > 0 and sum(written.values()) == ROWS
    same_cache(tmp_path / "cache", single_process_cache)


@pytest.mark.slow
def test_a_rank_killed_midway_resumes_to_the_same_cache(converted_root, single_process_cache, same_cache, tmp_path):
    cache = tmp_path / "cache"
    launcher = subprocess.Popen(_torchrun(converted_root, cache), env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and launcher.poll() is None and _done_rows(cache) == 0:
            time.sleep(0.01)
        victim = _worker(launcher, 1)
        assert victim is not None, "the run ended before a rank could be killed"
        os.kill(victim, signal.SIGKILL)
        assert launcher.wait(timeout=120) != 0  # torchrun stops the other rank and fails
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert not all(d["complete"] for d in read_manifest(cache)["datasets"].values())
    assert 0 < _done_rows(cache) < ROWS
    run = subprocess.run(_torchrun(converted_root, cache), env=ENV, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-4000:]
    same_cache(cache, single_process_cache)


def test_finalize_refuses_until_every_task_has_filled_its_shards(converted_root, single_process_cache, same_cache, tmp_path):
    """The three steps as a datatrove pipeline runs them: tasks in any order, in separate calls."""
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny())
    roots, cache = [converted_root / n for n in SHARDED], tmp_path / "cache"
    prepare_cache(roots, cache, backbone_identity(backbone), token_shape(backbone), SHARD_ROWS, "float16")
    assert cache_shards(cache, roots, backbone, 2, 3, SHARD_BATCH, progress=False) > 0
    with pytest.raises(ValueError, match=r"rows not cached yet \{'rh20t_cfg3': \d+, 'rh20t_cfg6': \d+\}"):
        finalize_cache(cache, roots)
    assert not any(d["complete"] for d in read_manifest(cache)["datasets"].values())
    for rank in (1, 0):
        cache_shards(cache, roots, backbone, rank, 3, SHARD_BATCH, progress=False)
    finalize_cache(cache, roots)
    same_cache(cache, single_process_cache)


def test_a_task_whose_backbone_resolves_another_precision_is_refused(converted_root, tmp_path):
    """The launcher prepared the manifest with its backbone; a task on another machine where "auto" resolves
    otherwise (here int8 against fp32) must not write its tokens into that cache."""
    roots, cache = [converted_root / SHARDED[0]], tmp_path / "cache"
    launcher = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="fp32"))
    prepare_cache(roots, cache, backbone_identity(launcher), token_shape(launcher), SHARD_ROWS, "float16")
    task = FrozenViTBackbone(KeplerEncoderConfig.tiny(backbone_precision="int8"))
    with pytest.raises(ValueError, match=r"precision fp32\), refusing to add tokens of .*precision int8"):
        cache_shards(cache, roots, task, 0, 1, SHARD_BATCH, progress=False)
    assert cache_shards(cache, roots, launcher, 0, 1, SHARD_BATCH, progress=False) > 0


# Both caches round the same float32 tokens once: to fp16 (u = 2^-11) and to bf16 (2^-8) or int8 (half a step of
# the token's absmax / 127); relative to the token's absmax, they differ by at most the sum.
@pytest.mark.parametrize(("dtype", "tolerance"), [("bfloat16", tol.rounded(1.0, torch.bfloat16) + tol.rounded(1.0, torch.float16)),
                                                  ("int8", tol.quantized(1.0) + tol.rounded(1.0, torch.float16))])
def test_bf16_and_int8_tokens_stay_within_their_rounding_of_fp16(converted_root, single_process_cache, tmp_path, dtype, tolerance):
    name = "rh20t_cfg6"
    _, fp16 = open_dataset(single_process_cache, name)
    expected = np.concatenate([np.asarray(s, dtype=np.float32) for s in fp16])
    cache = cache_features([converted_root / name], tmp_path / dtype, KeplerEncoderConfig.tiny(), batch_size=SHARD_BATCH,
                           shard_rows=SHARD_ROWS, progress=False, token_dtype=dtype)
    assert read_manifest(cache)["token_dtype"] == dtype
    rows = CachedRows(cache, [name])
    got = rows.batch(np.arange(len(rows)))["vision_tokens"].numpy()
    # error per token relative to the token's largest value: what a per-token int8 scale bounds
    error = np.abs(got - expected).max(-1) / np.abs(expected).max(-1)
    assert error.max() < tolerance and error.mean() > 0
    # A bf16 training step gets the decoded tokens rounded once to bf16, never through fp16 (whose range
    # bf16 tokens may exceed, and which would round int8's decoded values twice).
    bf16 = rows.batch(np.arange(len(rows)), dtype=torch.bfloat16)["vision_tokens"]
    assert torch.equal(bf16, torch.from_numpy(got).to(torch.bfloat16))
    ratio = bytes_per_frame(cache) / bytes_per_frame(single_process_cache)
    assert (0.50 < ratio < 0.55) if dtype == "int8" else (0.99 < ratio < 1.01)
    cache_features([converted_root / name], cache, KeplerEncoderConfig.tiny(), progress=False)  # as kepler-train: any dtype


def test_caches_of_two_dtypes_never_mix(converted_root, single_process_cache):
    manifest = json.loads((single_process_cache / "manifest.json").read_text())
    assert manifest["token_dtype"] == "float16"
    with pytest.raises(ValueError, match="cache holds float16 tokens, refusing to add int8 ones"):
        cache_features([converted_root / SHARDED[0]], single_process_cache, KeplerEncoderConfig.tiny(), progress=False,
                       token_dtype="int8")
    with pytest.raises(ValueError, match=r"token_dtype \(--token-dtype\) must be one of"):
        cache_features([converted_root / SHARDED[0]], single_process_cache, KeplerEncoderConfig.tiny(), token_dtype="fp8")


def test_cli_names_the_token_dtypes_of_the_cache(capsys):
    from lerobot_kepler.training.cache import cli as cache_cli

    assert cache_cli.TOKEN_DTYPES == TOKEN_DTYPES
    with pytest.raises(SystemExit):
        cache_cli.main(["--dataset", "x", "--cache", "y", "--token-dtype", "fp8"])
    assert "--token-dtype: invalid choice: 'fp8'" in capsys.readouterr().err


def test_shards_starting_mid_video_decode_the_frames_of_a_front_to_back_pass(single_process_cache, tiny_cache):
    """Shards of 16 rows start mid-file, where decoding seeks to the keyframe before them (data.frames);
    tiny_cache has one shard per dataset, decoded from each file's first frame."""
    backbone = FrozenViTBackbone(KeplerEncoderConfig.tiny())  # the precision both caches resolved
    for name in SHARDED:
        _, sharded = open_dataset(single_process_cache, name)
        _, whole = open_dataset(tiny_cache, name)
        assert len(sharded) > 1
        # the same frames through the backbone in batches of SHARD_BATCH against one pass, each stored as fp16
        expected = np.asarray(whole[0], dtype=np.float32)
        bound = tol.backbone_outputs(np.abs(expected).max(), backbone) + tol.rounded(np.abs(expected).max(), np.float16, roundings=2)
        np.testing.assert_allclose(np.concatenate([np.asarray(s, dtype=np.float32) for s in sharded]), expected, rtol=0, atol=bound)


def test_a_shard_file_that_no_longer_fits_the_plan_is_named(tmp_path):
    """Shard files of a dataset re-converted with another row count, or read under another dtype, are refused."""
    from lerobot_kepler.training.cache.token_shards import TokenShard

    TokenShard(tmp_path, 0, 0, 16, 4, 8, "float16").open("r+")
    with pytest.raises(ValueError, match=r"tokens-00000.npy: holds float16 \[16, 4, 8\], the cache plan needs float16 \[20, 4, 8\]"):
        TokenShard(tmp_path, 0, 0, 20, 4, 8, "float16").open("r+")
    with pytest.raises(ValueError, match="the cache plan needs uint16"):
        TokenShard(tmp_path, 0, 0, 16, 4, 8, "bfloat16").open("r")
