"""`make bench`: run every benchmark module and write bench/results/<name>.json and summary.md.

Each module `bench/<name>.py` with a `run() -> dict` is a bench (found by listing the package, so a
new bench is picked up without editing this file); ratios are measured side by side inside one run
because absolute times on shared 2-core machines are noisy. A result may list `figures`: rows of
{"what", "figure", "reference", "ratio"} (each figure beside its reference); summary.md tabulates
those of every recorded result. `python -m bench.run encoder` runs one; `--results DIR` writes elsewhere
(bench/avx2.sh: the same benches with torch's kernels held to AVX2).
"""

from __future__ import annotations

import ast
import importlib
import json
import pkgutil
import sys
import time
from pathlib import Path

import bench
from bench import hardware
from lerobot_kepler.cli_args import ArgumentParser

RESULTS = Path(__file__).parent / "results"


def bench_names() -> list[str]:
    """The modules of bench/ that define a top-level `run()`: read from their source, so that listing them
    (in --help) imports no bench and so no torch."""
    names = sorted(m.name for m in pkgutil.iter_modules(bench.__path__) if m.name != "run")
    return [n for n in names if any(isinstance(node, ast.FunctionDef) and node.name == "run"
                                    for node in ast.parse((Path(bench.__path__[0]) / f"{n}.py").read_text()).body)]


def machine() -> dict:
    """The machine's description and its measured GEMM peaks (bench/hardware.py), recorded in every result."""
    return {**hardware.describe(), "peak": hardware.peaks()}


def summary_table(results: Path = RESULTS) -> str:
    """Markdown: one row per figure of every recorded result (results/*.json) that lists `figures`."""
    lines = ["| bench | what | figure | reference | ratio |", "|---|---|---|---|---|"]
    for path in sorted(results.glob("*.json")):
        name, result = path.stem, json.loads(path.read_text())
        for row in result.get("figures", []):
            lines.append(f"| {name} | {row['what']} | {row['figure']} | {row['reference']} | {row['ratio']} |")
    return "\n".join(lines) + "\n"


def main(names: list[str], results: Path = RESULTS) -> int:
    results.mkdir(parents=True, exist_ok=True)
    failed = []
    described = machine()  # once, before the benches load the cores
    print(json.dumps(described, indent=2), flush=True)
    for name in names or bench_names():
        print(f"== bench {name}", flush=True)
        started = time.time()
        try:
            result = importlib.import_module(f"bench.{name}").run()
        except Exception as err:  # one broken bench must not hide the others' figures
            failed.append(name)
            print(f"bench {name} failed: {err!r}", file=sys.stderr)
            continue
        result["machine"] = described
        result["wall_s"] = round(time.time() - started, 1)
        path = results / f"{name}.json"
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
        print(f"-> {path}")
    table = summary_table(results)
    (results / "summary.md").write_text(table)
    print(table)
    return 1 if failed else 0


if __name__ == "__main__":
    parser = ArgumentParser(prog="python -m bench.run", description=__doc__)
    parser.add_argument("names", nargs="*", help=f"benches to run (default all: {', '.join(bench_names())})")
    parser.add_argument("--results", type=Path, default=RESULTS, help="folder for <name>.json and summary.md")
    args = parser.parse_args()
    unknown = sorted(set(args.names) - set(bench_names()))
    if unknown:
        parser.error(f"unknown bench {unknown}; choose from {bench_names()}")
    sys.exit(main(args.names, args.results))
