"""One file name per role: where a file name of the package, the converters or a LeRobot plugin stands in
more than one folder, it names the same role in each (the allow-list below says which role, and why)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The package, the converters, and every LeRobot plugin distribution (lerobot_policy_*, lerobot_env_*).
FOLDERS = [ROOT / "lerobot_kepler", ROOT / "converters", ROOT / "kepler_fixtures", *ROOT.glob("*/lerobot_policy_*"), *ROOT.glob("*/lerobot_env_*")]

# Names whose role is the same in every folder that holds one.
SAME_ROLE = {
    "__init__.py": "a package: its docstring and its exports",
    "__main__.py": "`python -m <package>`: the package's command line",
    "cli.py": "a console script's argument parser and `main` (kepler-train, kepler-probe, kepler-monitor, ...)",
    "api.py": "the Python function behind its subpackage's console script (`probe`, `calibrate`/`evaluate`, `diagnose`)",
    "figures.py": "its subpackage's PNG figures, each with its recipe in the caption",
    "report.py": "its subpackage's results.json and Markdown report, rendered from one list of records",
    "trainer.py": "one training stage's loop and its config (pretraining: the backbone; training: the encoder)",
    "record.py": "a simulator recorder's config and the loop that writes its datasets (MetaWorld, robosuite)",
    "splits.py": "a converter's splits.csv: the group-held-out split of the datasets it wrote",
    "pipeline.py": "its subpackage's work as a datatrove pipeline on data.executors (the RH20T conversion, the feature cache)",
    "reader.py": "the reader of its subpackage's on-disk format (RH20T's raw scene files, the feature cache's shards)",
    # transformers' and LeRobot's fixed names for a model folder: model/ holds the encoder, the policy
    # plugin the policy; each file is that model's config or its nn.Module.
    "configuration_kepler.py": "a Kepler model's config (configuration_<name>.py)",
    "modeling_kepler.py": "a Kepler model's module (modeling_<name>.py)",
}
# Old module paths kept importable for one release: each stands for its new module and warns.
DEPRECATED_ALIASES = {"lerobot_kepler/processor_kepler.py": "lerobot_kepler.latent_step"}


def package_files() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in folder.rglob("*.py")
                  if "__pycache__" not in p.parts and p.relative_to(ROOT).as_posix() not in DEPRECATED_ALIASES)


def test_a_file_name_in_two_folders_names_one_role():
    places = defaultdict(list)
    for path in package_files():
        places[path.name].append(path.relative_to(ROOT).as_posix())
    repeated = {name: paths for name, paths in places.items() if len(paths) > 1 and name not in SAME_ROLE}
    assert not repeated, ("file names that stand in several folders with different roles (rename them to what each "
                          f"is, or add the name to SAME_ROLE with the role it has everywhere): {repeated}")


def test_the_scan_sees_the_package_the_converters_and_the_plugins():
    scanned = {p.relative_to(ROOT).parts[0] for p in package_files()}
    assert {"lerobot_kepler", "converters", "kepler_fixtures", "policies_stub", "env_plugin"} <= scanned


def test_a_deprecated_alias_only_stands_for_its_new_module():
    for alias, new in DEPRECATED_ALIASES.items():
        text = (ROOT / alias).read_text()
        assert "DeprecationWarning" in text and f"sys.modules[__name__] = {new.rsplit('.', 1)[1]}" in text, alias
        assert (ROOT / (new.replace(".", "/") + ".py")).is_file(), new
