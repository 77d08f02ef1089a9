"""`lazy_exports`: a package's public names, imported from their modules on first use.

A package `__init__` that imported its modules would load torch, timm and LeRobot with the package, and
every CLI would pay seconds for them before it parses its arguments (tests/faults/test_fast_errors.py).
So each `__init__` names where its exports live, and a name's module is imported when the name is first
read (what transformers' `_LazyModule` does for every transformers package):

    _EXPORTS = {"train": "lerobot_kepler.training.trainer", ...}
    __all__ = sorted(_EXPORTS)
    __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

`deprecated` maps an old name to (module, new name): reading it warns with a FutureWarning that points
at the caller's line and returns the new object; old names stay out of `dir()` and `__all__`.
"""

from __future__ import annotations

import sys
import warnings
from importlib import import_module

# The frames of this file are skipped, so a warning names the line that read the old name, also where one
# package forwards the name to another package's `__getattr__`.
_SKIPPED = (__file__,)


def lazy_exports(package: str, exports: dict[str, str], deprecated: dict[str, tuple[str, str]] | None = None):
    """-> (`__getattr__`, `__dir__`) for the module `package`; exports: {name: module that defines it}."""
    deprecated = deprecated or {}

    def module_getattr(name: str):
        if name in exports:
            value = getattr(import_module(exports[name]), name)
            setattr(sys.modules[package], name, value)  # later reads are plain attribute reads
            return value
        if name in deprecated:
            module, new = deprecated[name]
            warnings.warn(f"{name} is deprecated: use {new} (from {module} import {new}); the alias goes in the next release",
                          FutureWarning, skip_file_prefixes=_SKIPPED)
            return getattr(import_module(module), new)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def module_dir() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(exports))

    return module_getattr, module_dir
