"""Row selection of the trainer's variants (group split, specialists, data-budget-matched subset) and the
batches the trainer reads (synchronously or prefetched on a background thread)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_kepler.training.data import CachedRows, epoch_order, prefetch
from lerobot_kepler.training.trainer import _train_rows

NAMES = [f"rh20t_cfg{i}" for i in range(1, 8)]


def test_train_rows_are_train_groups_of_the_chosen_robots(tiny_cache, train_config, tmp_path):
    rows = CachedRows(tiny_cache, NAMES)
    everything = _train_rows(train_config(tmp_path), rows)
    assert not rows.fields["held_out"][everything].any() and len(everything) == (~rows.fields["held_out"]).sum()
    train_groups, held_groups = set(rows.fields["group"][everything]), set(rows.fields["group"][rows.select(held_out=True)])
    assert not train_groups & held_groups
    ur5 = _train_rows(train_config(tmp_path, robots=["ur5"]), rows)
    assert set(rows.robot_type[ur5]) == {"ur5"} and set(ur5) <= set(everything)
    with pytest.raises(KeyError, match="unknown robot_type"):
        rows.select(held_out=False, robots=["ur6"])


def test_budget_matched_subset_spans_robots_with_the_specialists_row_count(tiny_cache, train_config, tmp_path):
    rows = CachedRows(tiny_cache, NAMES)
    ur5 = _train_rows(train_config(tmp_path, robots=["ur5"]), rows)
    matched = _train_rows(train_config(tmp_path, budget_like_robots=["ur5"]), rows)
    assert len(matched) == len(ur5) and len(set(rows.robot_type[matched])) > 1
    assert np.array_equal(matched, _train_rows(train_config(tmp_path, budget_like_robots=["ur5"]), rows))
    assert not np.array_equal(matched, _train_rows(train_config(tmp_path, budget_like_robots=["ur5"], seed=1), rows))


def test_batch_gathers_tokens_and_vision_only_masks_state(tiny_cache):
    rows = CachedRows(tiny_cache, NAMES)
    pick = epoch_order(np.arange(len(rows)), seed=0, epoch=0)[:16]
    batch = rows.batch(pick)
    assert batch["vision_tokens"].shape == (16, 196, 192) and batch["motor_mask"].any()
    first = rows.dataset_id[pick[0]], rows.local_row[pick[0]]
    assert np.array_equal(batch["vision_tokens"][0].numpy(), rows.tokens[first[0]][0][first[1]].astype(np.float32))  # fp16 -> fp32 is exact
    masked = rows.batch(pick, state_masked=True)
    assert not masked["motor_mask"].any() and not masked["ee_mask"].any()
    assert np.array_equal(epoch_order(np.arange(50), 0, 3), epoch_order(np.arange(50), 0, 3))


def test_prefetching_yields_the_synchronous_batches_in_order(tiny_cache):
    rows = CachedRows(tiny_cache, NAMES)
    order = epoch_order(np.arange(len(rows)), seed=0, epoch=1)
    chunks = [order[i : i + 24] for i in range(0, 120, 24)]
    for dtype in (torch.float32, torch.bfloat16):
        expected = [rows.batch(chunk, dtype=dtype) for chunk in chunks]
        got = list(prefetch(lambda chunk: rows.batch(chunk, dtype=dtype), chunks, depth=2))  # noqa: B023 (consumed within this iteration)
        assert len(got) == len(expected)
        for a, b in zip(expected, got):
            assert a.keys() == b.keys() and b["vision_tokens"].dtype == dtype
            for k in a:
                assert torch.equal(a[k], b[k]), k
    # bf16 tokens are the fp32 tokens cast once (the cache holds fp16)
    assert torch.equal(rows.batch(chunks[0], dtype=torch.bfloat16)["vision_tokens"], expected[0]["vision_tokens"].float().bfloat16())
    early = prefetch(lambda chunk: rows.batch(chunk), chunks, depth=3)
    assert torch.equal(next(early)["vision_tokens"], rows.batch(chunks[0])["vision_tokens"])
    early.close()  # a loop that stops early: queued gathers are cancelled, nothing hangs
    with pytest.raises(ValueError, match="depth"):
        next(prefetch(rows.batch, chunks, depth=0))


def _cache_with_a_scene(tiny_cache, tmp_path, name: str, width: int):
    """A copy of the tiny cache (tokens linked) whose dataset `name` holds a scene column and its mask."""
    import shutil

    from lerobot_kepler.spec import features as kf

    shutil.copy(tiny_cache / "manifest.json", tmp_path / "manifest.json")
    for dataset in NAMES:
        (tmp_path / dataset).mkdir()
        for path in (tiny_cache / dataset).iterdir():
            (tmp_path / dataset / path.name).symlink_to(path)
    rows_file = tmp_path / name / "rows.npz"
    with np.load(rows_file.resolve()) as rows:
        fields = dict(rows)
    n = len(fields["held_out"])
    fields[kf.SCENE_STATE] = np.random.default_rng(0).normal(size=(n, width)).astype(np.float32)
    fields[kf.SCENE_STATE_MASK] = np.ones((n, width), np.float32)
    fields[kf.SCENE_STATE_MASK][:, -1] = 0  # a padded entry
    rows_file.unlink()
    np.savez(rows_file, **fields)
    return tmp_path, fields[kf.SCENE_STATE]


def test_batches_carry_the_scene_padded_and_absent_where_a_dataset_has_none(tiny_cache, tmp_path):
    from lerobot_kepler.spec import features as kf

    cache, scene = _cache_with_a_scene(tiny_cache, tmp_path, NAMES[1], width=4)
    rows = CachedRows(cache, NAMES[:3], kf.SCENE_STATE, scene_dim=6)  # a wider encoder: the 2 extra entries pad
    first = np.flatnonzero(rows.dataset_id == 1)
    batch = rows.batch(first[:5])
    assert batch["scene"].shape == (5, 6) and torch.equal(batch["scene"][:, :3], torch.from_numpy(scene[:5, :3]))
    assert batch["scene_mask"][:, :3].all() and not batch["scene_mask"][:, 3:].any() and not batch["scene"][:, 3:].any()
    others = rows.batch(np.flatnonzero(rows.dataset_id != 1)[:5])
    assert not others["scene_mask"].any()  # datasets without the column: the scene is absent
    assert not rows.batch(first[:5], state_masked=True)["scene_mask"].any()  # the vision-only control sees none
    assert "scene" not in CachedRows(cache, NAMES[:3]).batch(first[:5])  # no scene feature asked for: off


def test_the_scene_feature_is_resolved_from_the_datasets_declarations(converted_root, tmp_path):
    import json

    from lerobot_kepler.data.datasets import find_datasets
    from lerobot_kepler.spec import features as kf
    from lerobot_kepler.training.data import resolve_scene

    roots = find_datasets([converted_root])[:2]
    assert resolve_scene("auto", roots) == (None, 0)  # no dataset declares a scene: off
    with pytest.raises(ValueError, match="no dataset"):
        resolve_scene(kf.ENVIRONMENT_STATE, roots)
    declared = tmp_path / roots[0].name / "meta"
    declared.mkdir(parents=True)
    info = json.loads((roots[0] / "meta" / "info.json").read_text())
    info["features"][kf.SCENE_STATE] = {"dtype": "float32", "shape": [17], "names": None}
    info["features"][kf.ENVIRONMENT_STATE] = {"dtype": "float32", "shape": [4], "names": None}
    (declared / "info.json").write_text(json.dumps(info))
    both = [tmp_path / roots[0].name, roots[1]]
    assert resolve_scene("auto", both) == (kf.SCENE_STATE, 17)
    assert resolve_scene(kf.ENVIRONMENT_STATE, both) == (kf.ENVIRONMENT_STATE, 4)  # only when asked
    assert resolve_scene("none", both) == (None, 0)
