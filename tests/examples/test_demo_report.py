"""`examples/demo_report.readme_section`: the README's demo tables rendered from results.json alone."""

import json

from lerobot_kepler.evaluation import report

from .scripts import load_example

readme_section = load_example("demo_report").readme_section


def _records():
    out = []
    for feature, base in (("kepler.z_v", 0.5), ("vo.z_v", 0.3), ("pixels", 0.6)):
        out.append({"experiment": "main", "feature": feature, "target": "none", "robot": "all", "metric": "rankme", "value": 16.54, "dim": 64})
        for i, target in enumerate(("motor", "ee", "force")):
            out.append({"experiment": "main", "feature": feature, "target": target, "robot": "all", "metric": "r2", "probe": "ridge",
                        "value": base - 0.1 * i, "se": 0.01 * (i + 1)})
    out.append({"experiment": "main", "feature": "kepler.z_v - vo.z_v", "target": "motor", "robot": "all", "metric": "r2_diff",
                "value": 0.2, "ci_low": 0.1, "ci_high": 0.3, "p": 0.001, "factor": "state in training", "matched": True})
    out.append({"experiment": "main", "feature": "kepler.z_v - pixels", "target": "motor", "robot": "all", "metric": "r2_diff",
                "value": -0.1, "ci_low": -0.2, "ci_high": 0.01, "p": 0.08, "factor": "floor"})
    return out


def test_readme_section_renders_the_records_with_their_stored_labels(tmp_path):
    labels = {"kepler.z_v": "Kepler z_v (export_terms objective)", "vo.z_v": "vision-only control z_v^vo (export_terms objective)"}
    records = _records()
    report.write(tmp_path, records, labels=labels)
    text = readme_section(json.loads((tmp_path / "results.json").read_text()))  # from results.json alone
    assert text == readme_section(records)
    assert "| raw pixels (24x24) | 64 | 16.5 | 0.600 ± 0.010 | 0.500 ± 0.020 | 0.400 ± 0.030 |" in text
    assert "| Kepler z_v (export_terms objective) | 64 | 16.5 | 0.500 ± 0.010 |" in text
    assert text.index("raw pixels") < text.index("Kepler z_v (export") < text.index("vision-only control z_v^vo")  # floor first
    assert ("| Kepler z_v (export_terms objective) − vision-only control z_v^vo (export_terms objective) | state in training | motor "
            "| 0.200 | [0.100, 0.300] | 0.001 |") in text


def test_an_unmatched_pair_is_labelled_so():
    records = _records()
    records[-2].update(matched=False, unmatched_settings="objective.name export_terms vs paper")
    assert "UNMATCHED (state in training; also objective.name export_terms vs paper)" in readme_section(records)
