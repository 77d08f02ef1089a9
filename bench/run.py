"""`make bench`: run every benchmark module and write bench/results/<name>.json.

Each module `bench/<name>.py` has `run() -> dict`; ratios are measured side by side inside one run
because absolute times on shared 2-core machines are noisy. `python -m bench.run encoder` runs one.
"""

from __future__ import annotations

import importlib
import json
import platform
import sys
import time
from pathlib import Path

import torch

BENCHES = ["converter", "encoder", "training"]
RESULTS = Path(__file__).parent / "results"


def main(names: list[str]) -> int:
    RESULTS.mkdir(parents=True, exist_ok=True)
    failed = []
    for name in names or BENCHES:
        print(f"== bench {name}", flush=True)
        started = time.time()
        try:
            result = importlib.import_module(f"bench.{name}").run()
        except Exception as err:  # one broken bench must not hide the others' figures
            failed.append(name)
            print(f"bench {name} failed: {err!r}", file=sys.stderr)
            continue
        result["machine"] = {"platform": platform.platform(), "cpu_threads": torch.get_num_threads(), "torch": torch.__version__}
        result["wall_s"] = round(time.time() - started, 1)
        path = RESULTS / f"{name}.json"
        path.write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
        print(f"-> {path}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
