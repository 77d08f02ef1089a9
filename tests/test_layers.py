"""The floors are a checked contract: import-linter's `layers` and `acyclic_siblings` contracts in
pyproject.toml hold on the tree, and they would catch an upward import or a circle."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")
# The floors, top to bottom, as the README's Layout section states them; a contract edited away fails here.
FLOORS = [
    "lerobot_policy_kepler | converters.metaworld",
    "lerobot_kepler.diagnostics",
    "lerobot_kepler.monitor | lerobot_kepler.encode_dataset",
    "lerobot_kepler.training | lerobot_kepler.pretraining | lerobot_kepler.evaluation",
    "lerobot_kepler.engine",
    "lerobot_kepler.processor_kepler",
    "lerobot_kepler.model | converters.rh20t | converters.contact_sheet",
    "lerobot_kepler.data",
    "lerobot_kepler.spec | lerobot_kepler.metrics | lerobot_kepler.bootstrap | lerobot_kepler.losses | lerobot_kepler.cli_args | lerobot_kepler.plotting",
]


def lint(tree: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), str(tree / "policies_stub")])}
    return subprocess.run([str(LINT)], cwd=tree, capture_output=True, text=True, env=env)


def contracts(tree: Path) -> list[dict]:
    return tomllib.loads((tree / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def test_the_floors_hold_and_every_declared_contract_was_checked():
    by_type = {c["type"]: c for c in contracts(ROOT)}
    assert by_type["layers"]["layers"] == FLOORS
    assert set(by_type["acyclic_siblings"]["ancestors"]) == {"lerobot_kepler", "converters", "lerobot_policy_kepler"}
    result = lint(ROOT)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert f"Contracts: {len(contracts(ROOT))} kept, 0 broken." in result.stdout


@pytest.fixture(scope="module")
def copy_of_tree(tmp_path_factory) -> Path:
    tree = tmp_path_factory.mktemp("tree")
    for name in ("lerobot_kepler", "converters", "policies_stub/lerobot_policy_kepler"):
        shutil.copytree(ROOT / name, tree / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


@pytest.mark.parametrize("module, line, broken", [
    ("lerobot_kepler/spec/features.py", "import lerobot_kepler.model.hub", "floors"),  # the data contract imports the model
    ("converters/rh20t/configs.py", "import lerobot_kepler.processor_kepler", "floors"),  # a converter imports the encoder
    ("lerobot_kepler/training/cli.py", "import lerobot_kepler.evaluation.api", "floors"),  # two rooms of one floor
    ("lerobot_kepler/pretraining/trainer.py", "import lerobot_kepler.training.objective", "floors"),  # pretraining beside training
    ("lerobot_kepler/engine/loop.py", "import lerobot_kepler.training.trainer", "floors"),  # the engine imports a trainer
    ("lerobot_kepler/evaluation/extractor.py", "import lerobot_kepler.evaluation.extractors", "no circles"),
])
def test_a_deliberately_broken_import_breaks_the_contract(copy_of_tree, module, line, broken):
    path = copy_of_tree / module
    original = path.read_text()
    try:
        path.write_text(original + f"\n{line}  # deliberately broken\n")
        result = lint(copy_of_tree)
    finally:
        path.write_text(original)
    assert result.returncode != 0
    assert any(ln.startswith(broken) and ln.endswith("BROKEN") for ln in result.stdout.splitlines()), result.stdout[-2000:]
