"""examples/shuffled_gap.py: each cell of the sweep changes one knob of its reference cell, nothing else."""

from pathlib import Path

from lerobot_kepler.evaluation.matching import differences

from .scripts import load_example

shuffled_gap = load_example("shuffled_gap")

CHANGED = {"epochs40": {"epochs"}, "epochs80": {"epochs"}, "sigreg25": {"objective.sigreg_weight", "objective.pred_weight"},
           "raw_targets": {"objective.target_norm"}, "d256": {"encoder.dim"}}


def test_every_cell_differs_from_its_reference_in_its_named_knob_only(tmp_path):
    assert set(shuffled_gap.REFERENCE) == set(shuffled_gap.CELLS) - {"base"} == set(CHANGED)

    def config(cell):
        return shuffled_gap.cell_config(["data"], tmp_path, cell, dict(shuffled_gap.BACKBONE), seed=0).to_dict()

    for cell, reference in shuffled_gap.REFERENCE.items():
        assert set(differences(config(cell), config(reference))) == CHANGED[cell], cell
    assert Path(config("base")["out"]).name == "base"  # and each cell trains into its own folder
