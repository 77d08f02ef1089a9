"""The feature cache is keyed by what its tokens came from. A dataset replaced by another at the same path
(or whose video bytes changed) was reused as cached, rc 0: its old tokens beside the new dataset's rows, so
training paired new states with old frames. Now the rerun is refused in one line naming the dataset and what
changed, with nothing touched; `--rebuild` recomputes it, equal to a fresh cache byte for byte."""

from __future__ import annotations

import json
import shutil

CACHE = "lerobot_kepler.training.cache.cli"
VIDEOS = "videos/observation.images.primary/"


def _cache(main_of, dataset, cache, *extra, also=()):
    return main_of(CACHE)("--dataset", *also, dataset, "--cache", cache, "--tiny", "--batch-size", 8, *extra)


def test_a_dataset_replaced_at_its_path_is_refused_and_rebuild_equals_a_fresh_cache(main_of, converted_copy, tmp_path,
                                                                                      refused, tree, same_cache):
    data = converted_copy(tmp_path)
    target, cache = data / "rh20t_cfg3", tmp_path / "cache"
    assert _cache(main_of, target, cache).returncode == 0
    shutil.rmtree(target)
    shutil.copytree(data / "rh20t_cfg1", target)  # another conversion, where the cached one was
    before = tree(cache)

    line = refused(_cache(main_of, target, cache), "kepler-cache", "dataset rh20t_cfg3", target, VIDEOS, "bytes", "rows", "--rebuild")
    assert "changed since its tokens were cached" in line
    assert tree(cache) == before  # the manifest too: no split fingerprint updated behind the refusal

    proc = _cache(main_of, target, cache, "--rebuild")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _cache(main_of, target, tmp_path / "fresh").returncode == 0
    same_cache(cache, tmp_path / "fresh")
    assert _cache(main_of, target, cache).returncode == 0  # the rebuilt cache is reused as it is
    same_cache(cache, tmp_path / "fresh")


def test_video_bytes_changed_at_the_same_size_are_named(main_of, converted_copy, tmp_path, refused, tree):
    data = converted_copy(tmp_path)
    target, cache = data / "rh20t_cfg3", tmp_path / "cache"
    assert _cache(main_of, target, cache).returncode == 0
    video = sorted((target / VIDEOS).rglob("*.mp4"))[0]
    raw = bytearray(video.read_bytes())
    raw[-1] ^= 0xFF  # one byte of the last sample: same size, other content
    video.write_bytes(bytes(raw))
    before = tree(cache)
    # with a new dataset named first: it is not added either, every dataset is checked before any is written
    line = refused(_cache(main_of, target, cache, also=[data / "rh20t_cfg1"]), "kepler-cache", "dataset rh20t_cfg3",
                   f"{video.relative_to(target)}: content differs (same {len(raw)} bytes)")
    assert "timestamps" not in line and tree(cache) == before


def test_a_cache_made_before_sources_were_recorded_gets_its_fingerprint_with_a_warning(main_of, converted_copy, tmp_path):
    target, cache = converted_copy(tmp_path) / "rh20t_cfg3", tmp_path / "cache"
    assert _cache(main_of, target, cache).returncode == 0
    manifest = json.loads((cache / "manifest.json").read_text())
    recorded = manifest["datasets"]["rh20t_cfg3"].pop("source")
    assert recorded["rows"] == manifest["datasets"]["rh20t_cfg3"]["num_rows"]
    (cache / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    tokens = {p.name: p.read_bytes() for p in (cache / "rh20t_cfg3").glob("tokens-*.npy")}
    proc = _cache(main_of, target, cache)  # kepler-cache logs to its stderr (logging.basicConfig)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "before its source was fingerprinted" in proc.stderr and "--rebuild" in proc.stderr
    assert json.loads((cache / "manifest.json").read_text())["datasets"]["rh20t_cfg3"]["source"] == recorded
    assert {p.name: p.read_bytes() for p in (cache / "rh20t_cfg3").glob("tokens-*.npy")} == tokens
