"""Every package `__init__` exports through `_lazy.lazy_exports`: importing a package loads none of its
modules, reading an export loads its module, `dir()` lists the exports, and an old name warns at the
line that reads it."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import pytest

import lerobot_kepler

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("lerobot_kepler", "lerobot_kepler.training", "lerobot_kepler.evaluation", "lerobot_kepler.monitor",
            "lerobot_kepler.pretraining", "lerobot_kepler.encode_dataset")


def test_importing_the_packages_loads_neither_torch_nor_importlib_metadata():
    code = (f"import sys\nfor p in {PACKAGES!r}: __import__(p)\n"
            "print(__import__('json').dumps([m for m in ('torch', 'timm', 'lerobot', 'importlib.metadata') if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out) == []


@pytest.mark.parametrize("package", PACKAGES)
def test_every_export_resolves_to_the_object_of_its_module_and_dir_lists_it(package):
    module = importlib.import_module(package)
    for name in module.__all__:
        assert name in dir(module)
        value = getattr(module, name)
        assert value is getattr(importlib.import_module(module._EXPORTS[name]), name)
    with pytest.raises(AttributeError, match=f"module '{package}' has no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018 (the attribute access is the test)


def test_the_version_is_the_one_pyproject_states():
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert lerobot_kepler.__version__ == version and "__version__" in dir(lerobot_kepler)


def test_an_old_name_warns_at_the_line_that_reads_it_and_stays_out_of_dir():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = lerobot_kepler.KeplerConfig
    assert old is lerobot_kepler.KeplerEncoderConfig
    assert [(w.category, w.filename) for w in caught] == [(FutureWarning, __file__)]
    assert "KeplerConfig" not in dir(lerobot_kepler) and "KeplerConfig" not in lerobot_kepler.__all__
