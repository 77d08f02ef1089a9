"""examples/objective_comparison.py refuses to probe a paired row whose two runs differ in more than its factor."""

import json

import pytest

from .scripts import load_example

objective_comparison = load_example("objective_comparison")


def _run(out, role, seed, **changes):
    objective, variant, overrides = objective_comparison.ROLES[role]
    run = out / "runs" / role / f"seed{seed}"
    (run / "pretrained_model").mkdir(parents=True)
    config = {"epochs": 20, "seed": seed, "variant": variant, "out": str(run), "objective": {"name": objective, **overrides}, **changes}
    (run / "train_config.json").write_text(json.dumps(config))
    link = out / "encoders" / role / f"seed{seed}"
    link.parent.mkdir(parents=True, exist_ok=True)
    link.symlink_to(run / "pretrained_model", target_is_directory=True)


def test_matched_pairs_pass_and_a_pair_trained_for_other_epochs_is_refused(tmp_path):
    for role in ("kepler", "vo", "nojsig"):
        _run(tmp_path, role, 0)
    objective_comparison.check_pairs(tmp_path, ["kepler", "vo", "nojsig"])  # kepler-vo: variant only; kepler-nojsig: joint_sigreg only
    _run(tmp_path, "export", 0)
    _run(tmp_path, "vo_export", 0, epochs=6)
    with pytest.raises(SystemExit, match="export vs vo_export .*epochs 20 vs 6"):
        objective_comparison.check_pairs(tmp_path, ["kepler", "vo", "export", "vo_export"])


def test_probe_features_put_the_frozen_baselines_after_the_encoders_and_drop_the_shuffled_copies_on_request(tmp_path):
    enc = tmp_path / "encoders"
    assert objective_comparison.features(tmp_path, ["kepler", "vo"], shuffled=False, baselines=("ptvit", "pca64")) == (
        f"kepler=kepler:{enc / 'kepler'},vo=kepler:{enc / 'vo'},ptvit,pca64")
    assert objective_comparison.features(tmp_path, ["export", "vo_export"]) == (
        f"export=kepler:{enc / 'export'},vo_export=kepler:{enc / 'vo_export'},export_shuffled=shuffled:{enc / 'export'}")


def test_a_probe_corpus_without_a_split_is_refused_before_any_training(tmp_path, capsys):
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "splits.csv").write_text("dataset,episode_index,split\n")
    with pytest.raises(SystemExit):
        objective_comparison.main(["--dataset", str(tmp_path / "train"), "--random-backbone", "--out", str(tmp_path / "out"),
                                   "--probe-dataset", str(tmp_path / "elsewhere")])
    assert f"--probe-dataset {tmp_path / 'elsewhere'}: no splits.csv" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
