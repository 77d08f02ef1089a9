"""Row selection of the trainer's variants: group split, specialists, data-budget-matched subset."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_kepler.training.data import CachedRows, epoch_order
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
    assert np.allclose(batch["vision_tokens"][0].numpy(), rows.tokens[first[0]][0][first[1]].astype(np.float32))
    masked = rows.batch(pick, state_masked=True)
    assert not masked["motor_mask"].any() and not masked["ee_mask"].any()
    assert np.array_equal(epoch_order(np.arange(50), 0, 3), epoch_order(np.arange(50), 0, 3))
