"""What the int8 backbone costs a probe: held-out R² of z_v with the same encoder at fp32 and int8.

The encoder of `make demo` is copied twice with only `backbone_precision` changed in its config.json
(fp32: timm's plain path; int8: dynamic int8 linears, `model/backbone.Int8Linear`), and both are probed
in one `kepler-probe` run on the demo corpus (same split, same ridge). The change of motor and ee R²
is set beside the probe's cluster-bootstrap SE.

    python -m examples.int8_probe                         # after `make demo`
    python -m examples.int8_probe --encoder runs/x/pretrained_model --dataset converted/ --out int8_probe/
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from lerobot_kepler.cli_args import ArgumentParser, positive_int

PRECISIONS = ("fp32", "int8")
TARGETS = ("motor", "ee")


def copy_at(encoder: Path, folder: Path, precision: str) -> Path:
    shutil.rmtree(folder, ignore_errors=True)  # main() refused an existing one without --overwrite
    shutil.copytree(encoder, folder)
    config = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**config, "backbone_precision": precision}, indent=2))
    return folder


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m examples.int8_probe", description=__doc__.split("\n")[0])
    p.add_argument("--encoder", type=Path, default=Path("demo_out/train/pretrained_model"), help="Kepler encoder folder")
    p.add_argument("--dataset", type=Path, default=Path("demo_out/lerobot"), help="converted dataset folder(s) to probe on")
    p.add_argument("--out", type=Path, default=Path("demo_out/int8_probe"), help="output folder (the two copies and the probe)")
    p.add_argument("--n-boot", type=positive_int, default=1000, help="cluster-bootstrap replicates")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier run's copies and probe in --out")
    args = p.parse_args(argv)
    taken = [args.out / name for name in (*PRECISIONS, "probe") if (args.out / name).exists()]
    if taken and not args.overwrite:
        p.error(f"--out {args.out}: {taken[0]} exists (pass --overwrite to replace it)")
    if not (args.encoder / "config.json").is_file():
        p.error(f"--encoder {args.encoder}: no config.json (run `make demo` first, or name a pretrained_model folder)")
    from lerobot_kepler.evaluation import probe

    copies = {precision: copy_at(args.encoder, args.out / precision, precision) for precision in PRECISIONS}
    records = probe([args.dataset], ",".join(f"{k}=kepler:{v}" for k, v in copies.items()), args.out / "probe",
                    experiments=["main"], n_boot=args.n_boot, figures=False)
    r2 = {(r["feature"].split(".")[0], r["target"]): r for r in records
          if r["metric"] == "r2" and r["robot"] == "all" and r["feature"].endswith(".z_v")}
    lines = ["| target | fp32 R² | int8 R² | int8 − fp32 | bootstrap SE (fp32) |", "|---|---|---|---|---|"]
    rows = []
    for target in TARGETS:
        if ("fp32", target) not in r2:
            continue
        a, b = r2["fp32", target], r2["int8", target]
        rows.append({"target": target, "fp32": a["value"], "int8": b["value"], "change": b["value"] - a["value"], "se": a["se"]})
        lines.append(f"| {target} | {a['value']:.4f} | {b['value']:.4f} | {b['value'] - a['value']:+.4f} | {a['se']:.4f} |")
    (args.out / "results.json").write_text(json.dumps({"encoder": str(args.encoder), "dataset": str(args.dataset), "rows": rows}, indent=1) + "\n")
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
