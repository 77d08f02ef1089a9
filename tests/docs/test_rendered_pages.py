"""Every measured number on README.md and the docs pages is a render of a committed results JSON.

A page holds each table between `<!-- NAME: PATH -->` and `<!-- /NAME -->`; `docs/render.py` renders block NAME
from the JSON at PATH (the demo's tables with `examples/demo_report.readme_section`, the kernel-path record with
`bench.kernel_paths.readme_table`, ...). A table typed by hand, or left from an older run, fails here; rerun
`python docs/render.py` to rewrite the pages from their JSONs.
"""

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _render_module():
    spec = importlib.util.spec_from_file_location("docs_render", ROOT / "docs" / "render.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["docs_render"] = module
    spec.loader.exec_module(module)
    return module


render = _render_module()
BLOCKS = [(page.relative_to(ROOT), name, path, body) for page in render.PAGES for name, path, body in render.blocks(page.read_text())]


def test_the_block_parser_reads_each_blocks_name_path_and_body():
    text = "intro\n<!-- demo-results: examples/results/x.json -->\n| a |\n|---|\n| 1 |\n<!-- /demo-results -->\nmid\n<!-- machine: b.json -->\n<!-- /machine -->\n"
    assert render.blocks(text) == [("demo-results", "examples/results/x.json", "| a |\n|---|\n| 1 |"), ("machine", "b.json", "")]
    assert render.blocks("no block here") == []


def test_rendering_a_page_replaces_a_stale_block_and_keeps_the_rest(tmp_path):
    record = {"machine": {"cpu_model": "AMD EPYC", "cpus": 2, "threads": 2, "torch": "2.11", "gpu": None}}
    (tmp_path / "r.json").write_text(json.dumps(record))
    path = str(tmp_path / "r.json")  # an absolute path joins onto ROOT as itself
    page = f"before\n<!-- machine: {path} -->\nMachine: typed by hand, 4 cores.\n<!-- /machine -->\nafter\n"
    new = render.rendered(page)
    assert new.startswith("before\n") and new.endswith("after\n")
    assert render.blocks(new) == [("machine", path, "Machine: AMD EPYC, 2 cores, 2 threads, torch 2.11, GPU none.")]


def test_an_unknown_block_name_is_an_error_naming_the_known_ones():
    with pytest.raises(KeyError, match="demo-results"):
        render.render("no-such-table", "bench/results/encoder.json")


def test_the_demo_tables_and_the_kernel_path_record_are_on_the_pages():
    named = {(name, path) for _, name, path, _ in BLOCKS}
    assert ("demo-results", "examples/results/demo_results.json") in named
    records = {str(p.relative_to(ROOT)) for p in (ROOT / "bench/results/test_isa").glob("*.json")}
    assert records <= {path for name, path in named if name == "test-isa"}  # one table per committed record


def test_the_per_robot_objective_table_shows_each_robots_pairs_on_ee_and_force_and_every_pair_on_the_mean(tmp_path):
    import numpy as np

    from lerobot_kepler.evaluation.experiments import Runner
    from lerobot_kepler.evaluation.scoring import RobotRows

    rng, robots, groups = np.random.default_rng(0), {}, np.repeat(np.arange(20), 10)
    for robot in ("panda", "ur5e"):
        y, ee = rng.normal(size=(200, 4)), rng.normal(size=(200, 15))
        feats = {name: [np.c_[y + noise * rng.normal(size=y.shape), ee[:, :6] + noise * rng.normal(size=(200, 6))]]
                 for name, noise in (("kepler.z_v", 0.5), ("export.z_v", 0.3), ("vo.z_v", 1.0), ("vo_export.z_v", 1.0), ("ptvit", 2.0))}
        robots[robot] = RobotRows(robot, 7, feats, {"motor": y, "ee": ee, "force": ee[:, :6]}, groups % 3 == 0,
                                  groups.astype(str), groups, np.tile(np.arange(10), 20), None)
    records = Runner(robots, n_boot=50).run(["objective"])
    run = {"corpus": "a recording", "episodes_per_arm": {"Panda": 9, "UR5e": 8}, "seeds": 1, "epochs": 2, "steps_per_epoch": 70,
           "status": "complete"}
    (tmp_path / "t.json").write_text(json.dumps({"records": records, "run": run}))
    text = render.render("objective-per-robot", str(tmp_path / "t.json"))
    mean, panda, ur5e = text.split("**Robot mean**")[1].split("**panda**")[0], *text.split("**panda**")[1].split("**ur5e**")
    assert "episodes per arm (train corpus) Panda 9, UR5e 8; 1 seed(s), 2 epoch(s) of 70 steps" in text
    assert "export_terms (default) − paper objective | objective | motor |" in mean  # the mean has every pair and target
    pick = {(r["feature"], r["target"], r["robot"]): r for r in records if r["metric"] == "r2_diff"}
    for robot, section in (("panda", panda), ("ur5e", ur5e)):
        assert "| motor |" not in section and " − paper objective |" not in section  # ee and force of ROBOT_PAIRS only
        for target in ("ee", "force"):
            rec = pick[("export.z_v - vo_export.z_v", target, robot)]
            assert f"| {target} | {rec['value']:.3f} | [{rec['ci_low']:.3f}, {rec['ci_high']:.3f}] |" in section
        r2 = [r for r in records if r["robot"] == robot and r["feature"] == "ptvit" and r["target"] == "force" and r["metric"] == "r2"][0]
        assert f"{r2['value']:.3f}" in section.split("a − b")[0]


@pytest.mark.parametrize(("page", "name", "path", "body"), BLOCKS, ids=[f"{p}:{n}:{j}" for p, n, j, _ in BLOCKS])
def test_each_block_equals_the_render_of_the_json_it_names(page, name, path, body):
    assert (ROOT / path).is_file(), f"{page}: block {name} names {path}, which is not committed"
    assert body == render.render(name, path), f"{page}: block {name} differs from {path}: run `python docs/render.py`"


# Numbers the prose may state: versions and settings, not measurements (a measured figure goes in a block).
SETTINGS = {"0.6.1", "3.12", "8.0", "0.25", "2%", "95%"}
MEASURED_LOOKING = re.compile(r"(?<![\w.\-/])(?:\d+\.\d+(?:\.\d+)?|\d+(?:\.\d+)?\s?%|\d+(?:\.\d+)?x)(?![\w.]*\w)")


def prose(text: str) -> str:
    """A page without its render blocks, code blocks and inline code: the text typed by hand."""
    text = render.BLOCK.sub("", text)
    text = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)
    return re.sub(r"`[^`\n]*`", "", text)


def test_prose_drops_blocks_and_code():
    text = "a 0.5 b\n<!-- machine: x.json -->\n1.25\n<!-- /machine -->\n```bash\nkepler-train --lr 0.001\n```\n`--sigreg 0.3`\n"
    assert MEASURED_LOOKING.findall(prose(text)) == ["0.5"]
    assert MEASURED_LOOKING.findall("4.57x faster, 87% of peak, 25.0 min, LeRobot 0.6.1, ViT-B/16, rh20t_cfg1") == ["4.57x", "87%", "25.0", "0.6.1"]


@pytest.mark.parametrize("page", render.PAGES, ids=[str(p.relative_to(ROOT)) for p in render.PAGES])
def test_the_prose_states_no_measured_number(page):
    found = sorted(set(MEASURED_LOOKING.findall(prose(page.read_text()))) - SETTINGS)
    assert not found, f"{page.relative_to(ROOT)}: {found} outside a render block; render them from a results JSON"
