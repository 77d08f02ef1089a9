"""The floors are a checked contract: import-linter's `layers` and `acyclic_siblings` contracts in
pyproject.toml hold on the tree, and they would catch an upward import or a circle. `examples/` stands
outside the house: scripts that call the package, which nothing else imports."""

from __future__ import annotations

import ast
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
    "lerobot_kepler.closed_loop | kepler_fixtures",
    "converters.metaworld | converters.robosuite",
    "lerobot_policy_kepler | lerobot_env_kepler",
    "lerobot_kepler.diagnostics",
    "lerobot_kepler.monitor | lerobot_kepler.encode_dataset",
    "lerobot_kepler.training | lerobot_kepler.pretraining | lerobot_kepler.evaluation",
    "lerobot_kepler.engine",
    "lerobot_kepler.latent_step",
    "lerobot_kepler.model | converters.rh20t | converters.contact_sheet",
    "lerobot_kepler.data",
    "lerobot_kepler.spec | converters.episode_splits | converters.recordings | converters.lossless_video | lerobot_kepler.metrics"
    " | lerobot_kepler.bootstrap | lerobot_kepler.losses | lerobot_kepler.cli_args | lerobot_kepler.plotting | lerobot_kepler._lazy",
]
ROOTS = {"lerobot_kepler", "converters", "lerobot_policy_kepler", "lerobot_env_kepler", "kepler_fixtures"}
# Each root package's folder; the two plugins are distributions of their own beside the main one.
SOURCES = ("lerobot_kepler", "converters", "kepler_fixtures", "policies_stub/lerobot_policy_kepler", "env_plugin/lerobot_env_kepler")


def lint(tree: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), str(tree / "policies_stub"), str(tree / "env_plugin")])}
    return subprocess.run([str(LINT)], cwd=tree, capture_output=True, text=True, env=env)


def contracts(tree: Path) -> list[dict]:
    return tomllib.loads((tree / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def test_the_floors_hold_and_every_declared_contract_was_checked():
    by_type = {c["type"]: c for c in contracts(ROOT)}
    assert by_type["layers"]["layers"] == FLOORS
    # One exception, named: the deprecated alias at the synthetic generator's old place.
    assert by_type["layers"]["ignored_imports"] == ["converters.rh20t.synth -> kepler_fixtures.rh20t_synth"]
    assert set(by_type["acyclic_siblings"]["ancestors"]) == ROOTS
    assert set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["root_packages"]) == ROOTS
    result = lint(ROOT)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert f"Contracts: {len(contracts(ROOT))} kept, 0 broken." in result.stdout


@pytest.fixture(scope="module")
def copy_of_tree(tmp_path_factory) -> Path:
    tree = tmp_path_factory.mktemp("tree")
    for name in SOURCES:
        shutil.copytree(ROOT / name, tree / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tree / "pyproject.toml")
    return tree


@pytest.mark.parametrize("module, line, broken", [
    ("lerobot_kepler/spec/features.py", "import lerobot_kepler.model.hub", "floors"),  # the data contract imports the model
    ("env_plugin/lerobot_env_kepler/kepler_metaworld.py", "import lerobot_kepler.closed_loop.config", "floors"),  # the env plugin imports the study
    ("converters/rh20t/configs.py", "import lerobot_kepler.latent_step", "floors"),  # a converter imports the encoder
    ("lerobot_kepler/training/cli.py", "import lerobot_kepler.evaluation.api", "floors"),  # two rooms of one floor
    ("lerobot_kepler/evaluation/extractors/base.py", "import lerobot_kepler.evaluation.extractors.parse", "no circles"),
    ("env_plugin/lerobot_env_kepler/latent_tap.py", "import converters.metaworld.record", "floors"),  # the env imports its recorder
    ("converters/rh20t/reader.py", "import kepler_fixtures.rh20t_synth", "floors"),  # a converter imports a fixture
    ("lerobot_kepler/training/cli.py", "import kepler_fixtures", "floors"),  # library code imports a fixture
    ("lerobot_kepler/pretraining/trainer.py", "import lerobot_kepler.training.objective", "floors"),  # pretraining beside training
    ("lerobot_kepler/engine/loop.py", "import lerobot_kepler.training.trainer", "floors"),  # the engine imports a trainer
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
    # e.g. "floors: imports point down BROKEN (1 ignored import)"
    assert any(ln.startswith(broken) and " BROKEN" in ln for ln in result.stdout.splitlines()), result.stdout[-2000:]



# Everything but examples/ itself: `import examples` finds whichever top-level `examples` is first on
# sys.path (draccus installs one), so only a script run from the repository root (`python -m examples.X`)
# may name it; tests load a script from its file (tests/examples/scripts.py) or run it as a subprocess.
NOT_EXAMPLES = ("lerobot_kepler", "converters", "kepler_fixtures", "bench", "policies_stub", "env_plugin", "tests")


def lines_importing_examples(source: str) -> list[int]:
    """Line numbers of every `import examples...` and `from examples... import`, at any depth."""
    lines = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names = [node.module]
        else:
            continue
        if any(n == "examples" or n.startswith("examples.") for n in names):
            lines.append(node.lineno)
    return sorted(lines)


def test_nothing_outside_examples_imports_examples():
    hits = [f"{path.relative_to(ROOT)}:{line}" for top in NOT_EXAMPLES for path in sorted((ROOT / top).rglob("*.py"))
            for line in lines_importing_examples(path.read_text())]
    assert hits == [], f"modules outside examples/ import examples: {hits}"
    planted = "import os\ndef f():\n    from examples.demo import SEED\nimport examples_of_mine\nimport examples\n"
    assert lines_importing_examples(planted) == [3, 5]
