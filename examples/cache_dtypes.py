"""What the cache's token dtype costs a probe: held-out ridge R² of joint sin/cos from mean-pooled
cached tokens, and bytes per frame, for float16, bfloat16 and int8 caches of the demo corpus.

    python -m examples.cache_dtypes                  # after `make demo` (its corpus and backbone)

Writes the three caches under OUT (default demo_out/cache_dtypes/) and prints one JSON line per dtype.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from lerobot_kepler.cli_args import ArgumentParser

import numpy as np

DTYPES = ("float16", "bfloat16", "int8")


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m examples.cache_dtypes", description=__doc__.split("\n")[0])
    p.add_argument("--demo", type=Path, default=Path("demo_out"), help="make demo's output folder")
    p.add_argument("--out", type=Path, default=None, help="output folder (default DEMO/cache_dtypes)")
    args = p.parse_args(argv)
    if not (args.demo / "backbone" / "pretrain_config.json").is_file():
        p.error(f"--demo {args.demo}: no backbone/pretrain_config.json (run `make demo` first)")
    from lerobot_kepler.data.datasets import find_datasets
    from lerobot_kepler.metrics import r2_score, ridge_probe
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.training.cache import bytes_per_frame, cache_features
    from lerobot_kepler.training.data import CachedRows

    pretrain = json.loads((args.demo / "backbone" / "pretrain_config.json").read_text())
    fields = {"backbone": pretrain["backbone"], "backbone_kwargs": dict(pretrain["model_kwargs"]),
              "image_size": pretrain["image_size"], "backbone_weights": str(args.demo / "backbone")}
    corpus = args.demo / "lerobot"
    names = [r.name for r in find_datasets([corpus])]
    out = args.out or args.demo / "cache_dtypes"
    reference = None
    for dtype in DTYPES:
        cache, start = out / dtype, time.time()
        cache_features([corpus], cache, KeplerEncoderConfig.tiny(**fields), progress=False, token_dtype=dtype)
        rows = CachedRows(cache, names)
        tokens = rows.vision_tokens(np.arange(len(rows)))
        x, y = tokens.mean(1), rows.fields["motor"][:, 0, :6, :2].reshape(len(rows), -1)  # joint sin/cos
        train, held = rows.select(held_out=False), rows.select(held_out=True)
        r2 = r2_score(y[held], ridge_probe().fit(x[train], y[train]).predict(x[held]))
        error = None if reference is None else float((np.abs(tokens - reference).max(-1) / np.abs(reference).max(-1)).mean())
        reference = tokens if reference is None else reference
        print(json.dumps({"dtype": dtype, "rows": len(rows), "train": len(train), "heldout": len(held),
                          "bytes_per_frame": round(bytes_per_frame(cache)), "probe_r2": round(float(r2), 5),
                          "mean_token_rel_err_vs_fp16": error, "s": round(time.time() - start, 1)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
