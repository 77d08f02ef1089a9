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
