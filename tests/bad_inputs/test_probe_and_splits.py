"""`kepler-probe` names bad arguments before extracting features; split fallbacks are loud and group-held-out."""

from __future__ import annotations

import pytest

PROG = "kepler-probe"
PROBE = "lerobot_kepler.evaluation.cli"


def test_an_unknown_experiment_fails_before_feature_extraction(cli, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path)
    proc = cli(PROBE, "--dataset", data / "rh20t_cfg3", "--features", "ptvit", "--out", tmp_path / "probe",
               "--experiments", "mian", timeout=120)
    refused(proc, PROG, "mian", "main")
    assert not (tmp_path / "probe").exists()


@pytest.mark.parametrize("flag, value", [("--n-boot", 0), ("--batch-size", -1), ("--mlp-epochs", 0), ("--experiments", ",")])
def test_bad_counts_are_named(main_of, tmp_path, refused, flag, value):
    proc = main_of(PROBE)("--dataset", tmp_path, "--features", "ptvit", "--out", tmp_path / "probe", flag, value)
    refused(proc, PROG, flag)
    assert not (tmp_path / "probe").exists()


def test_a_missing_split_file_is_named(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path)
    proc = main_of(PROBE)("--dataset", data / "rh20t_cfg3", "--features", "ptvit", "--out", tmp_path / "probe",
               "--split", tmp_path / "splitz.csv")
    refused(proc, PROG, tmp_path / "splitz.csv")
    assert not (tmp_path / "probe" / "cache").exists()


def test_without_splits_csv_the_fallback_warns_and_holds_out_whole_task_user_groups(main_of, converted_copy, tmp_path):
    from lerobot_kepler.data.datasets import load_dataset

    root = converted_copy(tmp_path)
    (root / "splits.csv").unlink()
    proc = main_of("lerobot_kepler.training.cache.cli")("--dataset", root / "rh20t_cfg1", "--cache", tmp_path / "cache", "--tiny")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "WARNING" in proc.stderr and "no split file" in proc.stderr and str(root / "rh20t_cfg1") in proc.stderr
    data = load_dataset(root / "rh20t_cfg1")
    assert data.split_source == "hash(cfg, task, user)"
    assert all(g.startswith("group=cfg1/task") and "/user" in g for g in set(data.group))
    for group in set(data.group):  # every (task, user) group lies on one side of the split
        assert len(set(data.held_out[data.group == group])) == 1


def test_an_unknown_split_label_is_named(main_of, converted_copy, tmp_path, refused):
    root = converted_copy(tmp_path)
    splits = root / "splits.csv"
    splits.write_text(splits.read_text().replace(",test,", ",tset,", 1))
    proc = main_of(PROBE)("--dataset", root / "rh20t_cfg3", root / "rh20t_cfg1", "--features", "ptvit", "--out", tmp_path / "probe")
    refused(proc, PROG, splits, "tset")
