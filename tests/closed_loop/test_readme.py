"""The closed-loop tables (closed_loop.readme) are rendered from a results.json: every record's
rate and interval appears in its row, training seeds and the two-level interval are named, and the
wall-clock and demonstration-sweep tables appear only where the study ran them. Results of the earlier
format (no seeds, budgets or demonstration counts) still render."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_kepler.closed_loop.readme import readme_section

REPO = Path(__file__).resolve().parents[2]
COMMITTED = REPO / "examples" / "results" / "closed_loop" / "results.json"


def _record(task, policy, value, low, high, demos=20, budget="equal_steps", seeds=3, steps=400):
    return {"task": task, "policy": policy, "value": value, "ci_low": low, "ci_high": high, "n_episodes": 50,
            "n_train_seeds": 0 if policy in ("expert", "random") else seeds, "demos": demos, "budget": budget,
            "train_steps": None if policy in ("expert", "random") else steps}


def _results() -> dict:
    records = [_record("pick-place-v3", "expert", 1.0, 0.93, 1.0), _record("pick-place-v3", "random", 0.0, 0.0, 0.07),
               _record("pick-place-v3", "act_images", 0.42, 0.30, 0.55), _record("pick-place-v3", "kepler_tokens", 0.58, 0.45, 0.70),
               _record("pick-place-v3", "act_images", 0.2, 0.1, 0.3, demos=5), _record("pick-place-v3", "kepler_tokens", 0.3, 0.2, 0.4, demos=5),
               _record("pick-place-v3", "act_images", 0.3, 0.2, 0.4, budget="wall_clock", steps=300),
               _record("pick-place-v3", "kepler_tokens", 0.7, 0.6, 0.8, budget="wall_clock", steps=2100)]
    comparisons = [{"task": "pick-place-v3", "a": "kepler_tokens", "b": "act_images", "difference": 0.16, "ci_low": 0.02,
                    "ci_high": 0.30, "p": 0.03, "demos": 20, "budget": "equal_steps"}]
    return {"config": {"tasks": ["pick-place-v3"], "wall_clock_budget": 600.0}, "records": records, "comparisons": comparisons,
            "wall_clock": {"pick-place-v3": {"act_images": {"samples_per_s": 8.0, "steps": 300},
                                             "kepler_tokens": {"samples_per_s": 56.0, "steps": 2100}}}}


def test_every_table_comes_from_the_records():
    text = readme_section(_results())
    assert "| task (group) | expert | act_images | kepler_tokens | random |" in text
    assert "| pick-place-v3 (hard) | 100% [93, 100] | 42% [30, 55] | 58% [45, 70] | 0% [0, 7] |" in text
    assert "3 training seeds per trained row" in text and "two-level bootstrap" in text and "20 demonstrations" in text
    assert "| pick-place | kepler_tokens − act_images | +0.16 | [+0.02, +0.30] | 0.03 |" in text
    assert "| pick-place | kepler_tokens | 56.0 | 2100 | 70% [60, 80] |" in text  # equal wall-clock: 7x the steps
    assert "| pick-place | act_images | 20% [10, 30] | 42% [30, 55] |" in text  # 5 then 20 demonstrations


def test_tables_a_study_did_not_run_are_left_out():
    results = _results()
    results["records"] = [r for r in results["records"] if r["demos"] == 20 and r["budget"] == "equal_steps"]
    text = readme_section(results)
    assert "wall-clock" not in text and "against demonstrations" not in text


def test_results_of_the_earlier_format_render():
    results = json.loads(COMMITTED.read_text())
    text = readme_section(results)
    assert f"Evaluation env seeds from {results['config']['eval_seed']}" in text and results["machine"]["cpu"] in text
    for r in results["records"]:
        assert f"{100 * r['value']:.0f}% [{100 * r['ci_low']:.0f}, {100 * r['ci_high']:.0f}]" in text


def _probe(task: str) -> dict:
    def score(feature, target, r2):
        return {"feature": feature, "target": target, "r2": r2, "ci_low": r2 - 0.1, "ci_high": r2 + 0.05}

    scores = [score("z_v", "object", 0.61), score("pixels", "object", 0.83), score("act_images", "object", 0.9),
              score("z_v", "goal", 0.2), score("pixels", "goal", 0.4)]
    differences = [{"a": "z_v", "b": "pixels", "target": "object", "difference": -0.22, "ci_low": -0.35, "ci_high": -0.1},
                   {"a": "act_images", "b": "pixels", "target": "object", "difference": 0.07, "ci_low": 0.01, "ci_high": 0.12},
                   {"a": "z_v", "b": "pixels", "target": "goal", "difference": -0.2, "ci_low": -0.3, "ci_high": -0.05}]
    return {task: {"scores": scores, "differences": differences, "n_held_out_episodes": 9}}


def test_the_scene_probe_table_renders_where_the_study_ran_it():
    results = _results()
    assert "Held-out R^2" not in readme_section(results)
    results["scene_probe"] = _probe("pick-place-v3")
    text = readme_section(results)
    assert "| task | target | z_v | pixels | act_images | z_v − pixels | act_images − pixels |" in text
    assert "| pick-place | object | 0.61 [0.51, 0.66] | 0.83 [0.73, 0.88] | 0.90 [0.80, 0.95] | -0.22 [-0.35, -0.10] | " \
           "+0.07 [+0.01, +0.12] |" in text
    assert "| pick-place | goal | 0.20 [0.10, 0.25] | 0.40 [0.30, 0.45] | - | -0.20 [-0.30, -0.05] | - |" in text
    assert "9 held-out demonstration episodes" in text


def test_the_settings_line_states_the_epochs_a_tiny_study_ran(tmp_path):
    """--tiny trains the backbone and the encoder one epoch each; the settings line says 1, not the defaults."""
    from dataclasses import asdict

    from lerobot_kepler.closed_loop.config import StudyConfig

    tiny, full = (StudyConfig(tasks=["reach-v3"], out=tmp_path / name, demos=2, train_steps=2, eval_episodes=1,
                                     tiny=name == "tiny") for name in ("tiny", "full"))
    assert (tiny.backbone_epochs, tiny.encoder_epochs) == (1, 1) and full.backbone_epochs > 1
    results = {**_results(), "config": {**asdict(tiny), "tasks": ["pick-place-v3"], "wall_clock_budget": 600.0}, "machine": {"cpu": "x", "cpus": 2, "device": "cpu"}}
    assert "backbone epochs 1, encoder epochs 1" in readme_section(results)
