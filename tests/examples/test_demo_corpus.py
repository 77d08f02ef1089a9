"""The demo's synthetic corpus can be read on held-out groups: enough (cfg, task, user) groups per
configuration, test and validation groups in every configuration, and a raw-pixel ridge read-out that scores
positive held-out motor R^2 (the floor of the demo's report)."""

from __future__ import annotations

import pytest

from converters.rh20t.configs import CONFIGS
from converters.rh20t.splits import splits_table
from kepler_fixtures.rh20t_synth import corpus_specs
from lerobot_kepler.evaluation import probe
from lerobot_kepler.evaluation.report import find

from .scripts import load_example

demo = load_example("demo")


def test_demo_corpus_has_held_out_groups_in_every_config():
    specs = [s for s in corpus_specs(demo.SEED, scenes_per_config=demo.SCENES_PER_CONFIG, frames_per_scene=demo.FRAMES,
                                     fixed_cameras=demo.FIXED_CAMERAS) if not s.human]
    table = splits_table((s.cfg, s.task, s.user) for s in specs)
    per_config = table.groupby("cfg")["split"].value_counts().unstack(fill_value=0)
    assert sorted(per_config.index) == sorted(CONFIGS)
    assert (per_config.sum(1) >= 14).all()  # every robot scene is its own group
    assert (per_config["test"] >= 2).all() and (per_config["train"] >= 5).all(), per_config
    assert (per_config["val"] >= 1).all(), per_config  # every configuration has a group to choose knobs on


@pytest.mark.slow
def test_raw_pixels_read_held_out_motor_state(readable_root, tmp_path):
    """A demo-style corpus (one robot, 2 configurations x 10 groups) lets raw pixels reach held-out motor state."""
    records = probe([readable_root], "pixels", tmp_path / "probe", experiments=["main"], n_boot=100, figures=False)
    motor = find(records, feature="pixels", robot="ur5", metric="r2", target="motor")
    assert motor["cluster"] == "group" and motor["ci_low"] > 0.0, motor
    assert "raw pixels (24x24)" in (tmp_path / "probe" / "report.md").read_text()
