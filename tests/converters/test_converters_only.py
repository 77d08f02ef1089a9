"""`converters/` holds converters only: no module in it imports a LeRobot env, a gym env or a simulator.
The simulator recorders record through the env plugin (lerobot_env_kepler), which owns the env classes."""

from __future__ import annotations

import ast
from pathlib import Path

CONVERTERS = Path(__file__).resolve().parents[2] / "converters"
# LeRobot's env classes and configs, gymnasium's Env, and the simulators behind them.
FORBIDDEN = ("lerobot.envs", "gymnasium", "gym", "metaworld", "mujoco", "robosuite")


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)  # `from lerobot import envs`
    return names


def forbidden(name: str) -> bool:
    return any(name == f or name.startswith(f + ".") for f in FORBIDDEN)


def test_no_converter_module_imports_an_env():
    modules = sorted(CONVERTERS.rglob("*.py"))
    assert len(modules) > 20  # the walk found the tree
    found = {str(p.relative_to(CONVERTERS)): sorted(n for n in imported_modules(p) if forbidden(n)) for p in modules}
    assert {k: v for k, v in found.items() if v} == {}


def test_the_check_sees_an_env_import(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from lerobot import envs\n    from lerobot.envs.metaworld import MetaworldEnv\n")
    assert {n for n in imported_modules(module) if forbidden(n)} == {"lerobot.envs", "lerobot.envs.metaworld",
                                                                    "lerobot.envs.metaworld.MetaworldEnv"}
