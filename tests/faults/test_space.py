"""A full disk: refused up front with one line naming the folder, the bytes needed and the bytes free;
a write that finds no room anyway names its file (never SIGBUS inside a mapped shard); after space is
freed, the same command resumes and ends where a run with room from the start does.

The capped folders are real tmpfs mounts (`capped` in conftest.py); where mounting is not permitted
those tests skip and `test_a_failed_preallocation_names_the_shard_simulated` covers the same code path."""

from __future__ import annotations

import errno
import os

import numpy as np
import pytest
from safetensors.torch import load_file

from lerobot_kepler.data.outputs import NoSpaceError, check_space, naming, preallocate

CACHE = "lerobot_kepler.training.cache.cli"
TRAIN = "lerobot_kepler.training.cli"
KIB = 1024


def _tokens(cache, name):
    from lerobot_kepler.training.cache import open_dataset

    return np.concatenate([np.asarray(s) for s in open_dataset(cache, name)[1]])


@pytest.fixture(scope="module")
def data(converted_copy, tmp_path_factory):
    return converted_copy(tmp_path_factory.mktemp("data")) / "rh20t_cfg3"


@pytest.fixture(scope="module")
def roomy_cache(data, tmp_path_factory):
    from lerobot_kepler.model.backbone import FrozenViTBackbone
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.training.cache import cache_features

    return cache_features([data], tmp_path_factory.mktemp("roomy") / "cache", FrozenViTBackbone(KeplerEncoderConfig.tiny()), progress=False)


def test_check_space_names_folder_needed_and_free(tmp_path):
    with pytest.raises(NoSpaceError, match=r"needs [\d,]+ bytes, the disk has [\d,]+ free") as err:
        check_space(tmp_path / "not" / "yet", 1 << 62, "a huge thing")
    assert str(tmp_path / "not" / "yet") in str(err.value) and "rerun the same command" in str(err.value)


def test_a_cache_that_does_not_fit_is_refused_then_resumes_once_space_is_freed(main_of, capped, regrow, data, roomy_cache, refused):
    folder = capped(512 * KIB)
    cache = folder / "cache"
    proc = main_of(CACHE)("--dataset", data, "--cache", cache, "--tiny")
    line = refused(proc, "kepler-cache", cache / data.name, "token shards", "bytes, the disk has", "free")
    assert not list((cache / data.name).glob("tokens-*.npy")), line  # refused before a shard was created
    regrow(folder, 64 * 1024 * KIB)
    proc = main_of(CACHE)("--dataset", data, "--cache", cache, "--tiny")
    assert proc.returncode == 0, proc.stderr[-2000:]
    np.testing.assert_array_equal(_tokens(cache, data.name), _tokens(roomy_cache, data.name))


def test_shards_are_preallocated_so_a_full_disk_fails_at_allocation_naming_the_file(capped):
    from lerobot_kepler.training.cache.token_shards import TokenShard

    folder = capped(256 * KIB)
    shard = TokenShard(folder, 0, 0, 64, num_tokens=64, vision_dim=192, dtype="float16")  # 1.5 MiB of tokens
    with pytest.raises(NoSpaceError, match="tokens-00000.npy: no space left") as err:
        shard.open("r+")
    assert str(folder / "tokens-00000.npy") in str(err.value)


def test_a_failed_preallocation_names_the_shard_simulated(tmp_path, monkeypatch):
    """Where no tmpfs can be mounted: the OS's ENOSPC answer to posix_fallocate, through the same code."""
    from lerobot_kepler.training.cache.token_shards import TokenShard

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "posix_fallocate", full)
    with pytest.raises(NoSpaceError, match="done-00000.npy: no space left"):
        TokenShard(tmp_path, 0, 0, 8, num_tokens=4, vision_dim=8, dtype="float16").open("r+")


def test_a_write_that_finds_the_disk_full_names_its_file(capped):
    folder = capped(64 * KIB)
    with pytest.raises(NoSpaceError, match="big.bin: no space left on the device"):
        with naming(folder / "big.bin"):
            (folder / "big.bin").write_bytes(b"x" * (256 * KIB))
    with pytest.raises(NoSpaceError, match="sparse.bin"):
        (folder / "sparse.bin").write_bytes(b"")
        os.truncate(folder / "sparse.bin", 256 * KIB)  # a sparse file costs nothing until its blocks are reserved
        preallocate(folder / "sparse.bin", 256 * KIB)


@pytest.mark.slow
def test_a_checkpoint_that_does_not_fit_is_refused_then_the_rerun_completes(main_of, capped, regrow, data, roomy_cache, tmp_path, refused):
    def args(out):
        return ["--dataset", data, "--out", out, "--cache", roomy_cache, "--tiny", "--epochs", 2, "--batch-size", 16, "--no-progress"]

    assert main_of(TRAIN)(*args(tmp_path / "reference")).returncode == 0
    folder = capped(128 * KIB)
    out = folder / "run"
    proc = main_of(TRAIN)(*args(out))
    refused(proc, "kepler-train", out, "a checkpoint", "bytes, the disk has", "free")
    assert not (out / "checkpoint").exists() and not (out / "checkpoint.tmp").exists()
    regrow(folder, 256 * 1024 * KIB)
    proc = main_of(TRAIN)(*args(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    expected = load_file(str(tmp_path / "reference" / "pretrained_model" / "model.safetensors"))
    got = load_file(str(out / "pretrained_model" / "model.safetensors"))
    assert all((expected[k] - got[k]).abs().max() <= 1e-6 for k in expected)


@pytest.mark.slow
def test_an_encoded_dataset_that_does_not_fit_is_refused_naming_the_work_folder(main_of, capped, regrow, data, tiny_encoder, refused):
    folder = capped(128 * KIB)
    args = ["--dataset", data, "--encoder", tiny_encoder, "--out", folder / "enc"]
    proc = main_of("lerobot_kepler.encode_dataset.cli")(*args)
    refused(proc, "kepler-encode-dataset", folder / ".enc.kepler-encode", "encoded copy", "bytes, the disk has")
    assert not (folder / "enc").exists()
    regrow(folder, 256 * 1024 * KIB)
    proc = main_of("lerobot_kepler.encode_dataset.cli")(*args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (folder / "enc" / "meta" / "info.json").is_file()


@pytest.mark.slow
def test_a_conversion_that_fills_the_disk_names_its_folder_then_resumes(main_of, capped, regrow, rh20t_root, converted_root,
                                                                        same_dataset, refused):
    # The converter cannot know its compressed size up front: the write that finds the disk full is named.
    folder = capped(300 * KIB)
    out = folder / "out"
    proc = main_of("converters.rh20t.__main__")("--src", rh20t_root, "--out", out, "--configs", 3)
    refused(proc, "kepler-convert-rh20t", out / ".rh20t_cfg3.partial", "no space left", "rerun the same command")
    assert not (out / "rh20t_cfg3").exists()
    regrow(folder, 64 * 1024 * KIB)
    proc = main_of("converters.rh20t.__main__")("--src", rh20t_root, "--out", out, "--configs", 3)
    assert proc.returncode == 0, proc.stderr[-2000:]
    same_dataset(out / "rh20t_cfg3", converted_root / "rh20t_cfg3")
