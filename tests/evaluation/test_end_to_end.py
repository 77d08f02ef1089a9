"""End to end on the tiny converted corpus: kepler-probe writes a report that agrees with its
results.json, caches features, trains the linear-head baseline, and a trained encoder beats an
untrained one on held-out motor state."""

import json
import re

import numpy as np
import pytest
import torch

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.evaluation import probe
from lerobot_kepler.evaluation.cli import main as cli_main
from lerobot_kepler.data.datasets import load_dataset
from lerobot_kepler.evaluation.extractors import CallableFeature, PTViT, extract
from lerobot_kepler.evaluation.extractors.linear_head import LinearHeadFeature, crop_tokens, train_linear_head
from lerobot_kepler.model.modeling_kepler import KeplerEncoder
from lerobot_kepler.spec import features as kf

NUMBER = re.compile(r"-?\d+\.\d+")


@pytest.fixture(scope="module")
def untrained_encoder(tmp_path_factory):
    torch.manual_seed(0)
    return KeplerEncoder(KeplerEncoderConfig.tiny()).save_pretrained(tmp_path_factory.mktemp("enc") / "untrained")


@pytest.mark.slow
def test_cli_report_numbers_are_results_json_numbers(tiny_converted_root, untrained_encoder, tmp_path):
    out = tmp_path / "probe"
    code = cli_main(["--dataset", str(tiny_converted_root), "--features", f"kepler:{untrained_encoder}", "ptvit", "pca64",
                     "--out", str(out), "--n-boot", "30", "--mlp-epochs", "3",
                     "--experiments", "main", "geometry", "storage", "probe_transfer", "force"])
    assert code == 0
    records = json.loads((out / "results.json").read_text())
    assert {"main", "geometry", "storage", "probe_transfer", "force"} <= {r["experiment"] for r in records}
    for r in records:
        assert {"feature", "target", "robot", "metric", "value"} <= set(r)
    assert any(r["robot"] == "all" and r["metric"] == "r2" and r["feature"] == "kepler.z_v" for r in records)
    # A kepler:DIR feature brings its controls: the weight-shuffled copy and the raw-pixel floor.
    assert {"shuffled.z_v", "pixels"} <= {r["feature"] for r in records if r["metric"] == "r2"}
    allowed = set()
    for r in records:
        for key in ("value", "std", "se", "ci_low", "ci_high", "p"):
            if isinstance(r.get(key), float) and np.isfinite(r[key]):
                allowed |= {f"{r[key]:.3f}", f"{r[key]:.1f}"}
        allowed |= {str(r.get("dim"))}
    report = (out / "report.md").read_text()
    tables = [line for line in report.splitlines() if line.startswith("|") and not line.startswith("|---")]
    cells = [n for line in tables for c in line.split("|")[1:-1] for n in NUMBER.findall(c)]
    assert cells and set(cells) <= allowed
    assert {"joint_angles.png", "crossmodal_gain.png", "pca_gripper.png", "spectra.png"} <= {p.name for p in out.iterdir()}
    assert list((out / "cache").rglob("*.npz"))  # features cached per dataset


def test_cli_names_a_bad_dataset(tmp_path, capsys):
    assert cli_main(["--dataset", str(tmp_path), "--features", "ptvit", "--out", str(tmp_path / "o")]) == 2
    assert "meta/info.json" in capsys.readouterr().err


@pytest.mark.slow
def test_linear_head_baseline_trains_and_extracts(tiny_converted_root, untrained_encoder, tmp_path):
    data = load_dataset(tiny_converted_root / "rh20t_cfg3")
    backbone = KeplerEncoder.from_pretrained(untrained_encoder).backbone
    views = crop_tokens(data, backbone, kf.IMAGE, max_frames=12)
    assert views.shape == (12, 6, backbone.vision_dim)
    head = train_linear_head(views, tmp_path / "head.safetensors", epochs=3)
    feats = extract(data, [LinearHeadFeature(backbone, head), PTViT(backbone)])
    assert feats["linhead"].shape == (len(data), 256) and np.isfinite(feats["linhead"]).all()


def _red_column_profile(images):
    """Reads the fixture's drawing: the red bar's column profile (q1) and the blue square's area (gripper)."""
    x = images.float() / 255
    return torch.cat([x[..., 0].mean(1), x[..., 2].mean((1, 2))[:, None]], 1)


@pytest.mark.slow
def test_a_feature_that_sees_the_state_beats_an_untrained_encoder(tiny_converted_root, untrained_encoder, tmp_path):
    """The probe protocol separates features: a callable that reads the drawn state out of the
    pixels must beat the untrained encoder's z_v on held-out motor state."""
    records = probe(tiny_converted_root, [CallableFeature("oracle", _red_column_profile), f"untrained=kepler:{untrained_encoder}"],
                    tmp_path / "probe", experiments=["main"], n_boot=50, figures=False)
    r2 = {r["feature"]: r["value"] for r in records if r["robot"] == "all" and r["target"] == "motor" and r["metric"] == "r2"}
    assert r2["oracle"] > r2["untrained.z_v"] + 0.2


@pytest.fixture(scope="module")
def learning_corpus(tmp_path_factory):
    """A converted synthetic corpus large enough for a stable held-out probe (3 robots with both target
    groups, 8 scenes each), a short fused training run on it, and that run's untrained starting point
    (same config and seed, zero epochs) as the control. The run uses `--objective export_terms`: on this
    corpus the paper's eq. (2) alone leaves kuka's trained z_v below its untrained start (held-out motor
    R^2 -0.39 vs -0.23), a z_v collapse, while export_terms beats it on every robot."""
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import generate_corpus
    from lerobot_kepler.training.trainer import TrainConfig, train

    root = tmp_path_factory.mktemp("learning")
    generate_corpus(root / "src", seed=1, configs=(1, 3, 6), scenes_per_config=8, frames_per_scene=48, traps="none",
                    human_per_config=0, progress=False)
    convert(root / "src", root / "converted")
    from lerobot_kepler.training.objective import ObjectiveConfig

    config = dict(datasets=[str(root / "converted")], cache=str(root / "cache"), tiny=True, batch_size=64, progress=False,
                  objective=ObjectiveConfig.named("export_terms"))
    trained = train(TrainConfig(out=str(root / "trained"), epochs=8, **config))
    untrained = train(TrainConfig(out=str(root / "untrained"), epochs=0, **config))
    return root / "converted", trained, untrained


@pytest.mark.slow
def test_trained_encoder_beats_untrained_on_held_out_motor(learning_corpus, tmp_path):
    """kepler-probe's main-table protocol: the trained z_v recovers held-out motor state better than the
    same encoder untrained, overall and on each robot."""
    converted, trained, untrained = learning_corpus
    records = probe(converted, [f"trained=kepler:{trained}", f"untrained=kepler:{untrained}"],
                    tmp_path / "probe", experiments=["main"], n_boot=50, figures=False)
    r2 = {(r["feature"], r["robot"]): r["value"] for r in records if r["target"] == "motor" and r["metric"] == "r2"}
    for robot in ("all", "flexiv", "ur5", "kuka"):
        assert r2[("trained.z_v", robot)] > r2[("untrained.z_v", robot)], robot
