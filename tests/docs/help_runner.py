"""Run many tools' `--help` in one Python process, so their shared imports (torch, lerobot) load once.

    python tests/docs/help_runner.py < calls.json > results.json

Each call is {"kind": "script" | "module" | "path", "target": ..., "argv": [prog, sub..., "--help"]}: a console
script (its entry point is loaded and called), a `python -m` module or a `python FILE.py` script, run as
`__main__` with that argv. Each result is {"code": exit status, "output": what it printed}.
"""

from __future__ import annotations

import contextlib
import io
import json
import runpy
import sys
from importlib.metadata import entry_points


def run(call: dict) -> dict:
    out = io.StringIO()
    code = 0
    saved = sys.argv
    sys.argv = list(call["argv"])
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            if call["kind"] == "script":
                (ep,) = entry_points(group="console_scripts", name=call["target"])
                result = ep.load()()
                code = result if isinstance(result, int) else 0
            elif call["kind"] == "module":
                runpy.run_module(call["target"], run_name="__main__", alter_sys=True)
            else:
                runpy.run_path(call["target"], run_name="__main__")
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else (0 if stop.code is None else 1)
    except Exception as err:  # reported as this call's failure; the next call still runs
        code, out = 1, io.StringIO(out.getvalue() + f"\n{type(err).__name__}: {err}")
    finally:
        sys.argv = saved
    return {"code": code, "output": out.getvalue()}


def main() -> int:
    sys.path.insert(0, ".")  # the repository root: `python -m examples.x` finds this repository's examples first
    calls = json.load(sys.stdin)
    results = [run(call) for call in calls]
    sys.__stdout__.write(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
