"""The invalid-state monitor: predictors travel with the encoder, stream = batch, calibration on held-out rows,
and `kepler-monitor evaluate` against the untrained-encoder control."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from lerobot_kepler.spec import features as kf
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.monitor import SurpriseMonitor, calibrate
from lerobot_kepler.monitor.api import calibration_rows
from lerobot_kepler.monitor.cli import main
from lerobot_kepler.model.predictors import PREDICTORS_WEIGHTS

from .. import tolerances as tol


def test_trainer_exports_the_predictors_and_they_load_strictly(trained_run, tmp_path):
    folder = trained_run / "pretrained_model"
    monitor = SurpriseMonitor.from_pretrained(trained_run)  # the kepler-train folder resolves to pretrained_model/
    stored = load_file(str(folder / PREDICTORS_WEIGHTS))
    assert torch.equal(stored["heads.v.1.weight"], monitor.predictors.heads["v"][1].weight)
    assert (monitor.predictors.moments.count > 0).all()  # training kept the target moments the scores use
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in folder.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    save_file({k: v for k, v in stored.items() if not k.startswith("heads.e.")}, str(broken / PREDICTORS_WEIGHTS))
    with pytest.raises(ValueError, match=f"{PREDICTORS_WEIGHTS}.*missing keys"):
        SurpriseMonitor.from_pretrained(broken)


def _packet(batch: int, vision_dim: int) -> dict:
    g = torch.Generator().manual_seed(3)
    return {"vision_tokens": torch.randn(batch, 196, vision_dim, generator=g), "motor": torch.randn(batch, 1, 8, 3, generator=g),
            "motor_mask": torch.ones(batch, 8, 3, dtype=torch.bool), "ee": torch.randn(batch, 13, 15, generator=g),
            "ee_mask": torch.ones(batch, 13, dtype=torch.bool)}


def test_streaming_score_equals_batch_score(trained_run):
    monitor = SurpriseMonitor.from_pretrained(trained_run)
    packet = _packet(5, monitor.encoder.config.vision_dim)
    packet["ee_mask"][2] = False  # a frame without F/T: no ee score
    batch = monitor.score(packet)
    stream = monitor.stream()
    # one frame against five through the fuser, the EMA target and the heads (`tolerances.network`); a score is a
    # mean of squares of differences of their outputs, which doubles their relative error
    keys = packet["vision_tokens"].shape[1] + packet["motor_mask"].shape[1] + packet["ee_mask"].shape[1] + 1
    scored = torch.nn.ModuleList([monitor.encoder.fuser, monitor.predictors])
    for i in range(5):
        step = stream.step({k: v[i] for k, v in packet.items()})
        for name, value in step.items():
            np.testing.assert_allclose(value, batch[name][i], atol=0, rtol=tol.network(2.0, *tol.matrix_products(scored, keys)),
                                       equal_nan=True, err_msg=name)
    for score in ("e", "e_from_v"):
        assert np.isnan(batch[score][2]) and np.isfinite(batch[score][[0, 1, 3, 4]]).all()
    mean = tol.reordered(5, 1.0, np.float64)  # means of at most 5 non-negative float64 scores, summed in other orders
    np.testing.assert_allclose(batch["combined"][2], np.mean([batch[s][2] for s in ("v", "m", "m_from_v")]), rtol=mean)
    np.testing.assert_allclose(batch["eq2"][2], np.mean([batch[s][2] for s in ("v", "m")]), rtol=mean)
    np.testing.assert_allclose(batch["eq2"][0], np.mean([batch[s][0] for s in ("v", "m", "e")]), rtol=mean)
    np.testing.assert_allclose(batch["combined"][0], np.mean([batch[s][0] for s in ("v", "m", "e", "m_from_v", "e_from_v")]), rtol=mean)


def test_calibration_reads_held_out_valid_rows_only(trained_run, converted_root):
    monitor = SurpriseMonitor.from_pretrained(trained_run)
    data = load_dataset(converted_root / "rh20t_cfg3")
    assert data.held_out.any() and (~data.held_out).any()
    base = calibrate(monitor, [data], false_alarm_rate=0.1, progress=False)
    stats = base["robots"]["ur5"]["combined"]
    assert stats["n"] == len(calibration_rows(data)) == int(data.held_out.sum())
    assert stats["q50"] <= stats["threshold"] <= stats["q99"] or stats["threshold"] <= stats["q99"]
    state = data.columns[kf.STATE]
    state[~data.held_out, kf.MAX_JOINTS] = 5.0  # absurd gripper widths on train rows: must not matter
    assert calibrate(monitor, [data], false_alarm_rate=0.1, progress=False)["robots"] == base["robots"]
    state[data.held_out, kf.MAX_JOINTS] = 5.0  # ... while the held-out rows are what it reads
    assert calibrate(monitor, [data], false_alarm_rate=0.1, progress=False)["robots"] != base["robots"]


@pytest.mark.slow
def test_evaluate_cli_beats_the_untrained_encoder_on_out_of_range_state(trained_run, converted_root, tmp_path, capsys):
    out = tmp_path / "eval"
    main(["evaluate", "--encoder", str(trained_run / "pretrained_model"), "--dataset", str(converted_root), "--out", str(out),
          "--n-boot", "100"])
    records = json.loads((out / "results.json").read_text())
    keys = [(r["corruption"], r["robot"], r["metric"]) for r in records]
    assert len(keys) == len(set(keys)) and ("out_of_range", "all", "auroc") in keys and ("scene_swap", "all", "auroc") in keys
    pooled = next(r for r in records if r["corruption"] == "out_of_range" and r["robot"] == "all")
    assert pooled["score"] == "eq2"  # the headline is the paper's score; combined is reported beside it
    assert pooled["value"] > pooled["control_untrained"]["value"]
    assert pooled["ci_low"] <= pooled["value"] <= pooled["ci_high"]
    assert pooled["combined"]["value"] != pooled["value"] and "combined" in pooled["control_untrained"]
    assert pooled["vs_untrained"]["eq2"]["diff"] == pytest.approx(pooled["value"] - pooled["control_untrained"]["value"])
    for name in ("roc_out_of_range.png", "roc_out_of_range_combined.png", "roc_scene_swap.png", "roc_scene_swap_combined.png"):
        assert (out / name).stat().st_size > 10_000, name
    assert "eq. (2) AUROC" in (out / "results.md").read_text()
    # an existing results.json is refused (kepler-monitor's input errors: one line on stderr, exit status 2)
    assert main(["evaluate", "--encoder", str(trained_run), "--dataset", str(converted_root), "--out", str(out)]) == 2
    assert "results.json exists" in capsys.readouterr().err


def _scores(eq2, combined, v):
    return {"eq2": np.asarray(eq2, float), "combined": np.asarray(combined, float), "v": np.asarray(v, float),
            **{k: np.full(len(eq2), np.nan) for k in ("m", "e", "m_from_v", "e_from_v")}}


def test_auroc_record_headline_is_eq2_with_combined_and_the_paired_untrained_difference():
    """Known answer: the trained eq. (2) score separates corrupted from valid frames perfectly (AUROC 1),
    its combined score not at all (0.5: the same values for both), and the untrained monitor is noise."""
    from lerobot_kepler.monitor.api import _auroc_record

    rng = np.random.default_rng(0)
    n = 120
    groups = np.repeat(np.arange(12), n // 12)
    flat = rng.normal(size=n)
    trained = (_scores(rng.uniform(0, 1, n), flat, flat), _scores(rng.uniform(2, 3, n), flat, flat))
    untrained = (_scores(*rng.normal(size=(3, n))), _scores(*rng.normal(size=(3, n))))
    rec = _auroc_record({"kepler": trained, "untrained": untrained}, groups, n_boot=200, seed=0, stream="ur5")
    assert rec["value"] == 1.0 and rec["ci_low"] == pytest.approx(1.0)
    assert rec["combined"]["value"] == pytest.approx(0.5)
    assert rec["by_score"] == {"v": pytest.approx(0.5)}  # per-term scores without values are left out
    assert abs(rec["control_untrained"]["value"] - 0.5) < 0.15
    vs = rec["vs_untrained"]["eq2"]
    assert vs["diff"] == pytest.approx(1.0 - rec["control_untrained"]["value"]) and vs["ci_low"] > 0 and vs["p"] < 0.01
