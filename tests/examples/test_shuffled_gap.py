"""examples/shuffled_gap.py: each cell of the sweep changes one knob of its reference cell, nothing else."""

from pathlib import Path

from examples.shuffled_gap import BACKBONE, CELLS, REFERENCE, cell_config
from lerobot_kepler.evaluation.matching import differences

CHANGED = {"epochs40": {"epochs"}, "epochs80": {"epochs"}, "sigreg25": {"objective.sigreg_weight", "objective.pred_weight"},
           "raw_targets": {"objective.target_norm"}, "d256": {"encoder.dim"}}


def test_every_cell_differs_from_its_reference_in_its_named_knob_only(tmp_path):
    assert set(REFERENCE) == set(CELLS) - {"base"} == set(CHANGED)

    def config(cell):
        return cell_config(["data"], tmp_path, cell, dict(BACKBONE), seed=0).to_dict()

    for cell, reference in REFERENCE.items():
        assert set(differences(config(cell), config(reference))) == CHANGED[cell], cell
    assert Path(config("base")["out"]).name == "base"  # and each cell trains into its own folder
