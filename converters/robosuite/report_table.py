"""`python -m converters.robosuite.report_table DIR/record_report.json`: the README's tables, from the report.

Per dataset: episodes, successes (robosuite's criterion), frames, recording speed (frames/s, with the
machine's 1-minute load when it finished), and the zeroed wrist force |F| (N) at contact and in free motion
(median, and the free-motion maximum). Markdown on stdout.
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_kepler.cli_args import ArgumentParser


def _n(value, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def tables(report: dict) -> str:
    rows = ["| dataset | episodes | success | frames | frames/s | load | contact frames | median F contact (N) | median F free (N) | max F free (N) |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for d in report["datasets"]:
        contact, free = d["ft_norm"]["contact"], d["ft_norm"]["free"]
        rows.append(f"| {d['dataset']} | {len(d['episodes'])} | {d['successes']}/{len(d['episodes'])} | {d['frames']} | "
                    f"{d['frames_per_s']:.2f} | {d['machine']['load_1min']:.1f} | {contact['frames']} | {_n(contact['median_N'])} | "
                    f"{_n(free['median_N'], 2)} | {_n(free['max_N'], 2)} |")
    frames = sum(d["frames"] for d in report["datasets"])
    seconds = sum(d["seconds"] for d in report["datasets"])
    rows.append(f"\nAll: {frames} frames in {seconds / 60:.1f} min of recording ({frames / seconds:.2f} frames/s); "
                f"splits (episodes) {report['splits']}.")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m converters.robosuite.report_table", description=__doc__.split("\n\n")[0])
    parser.add_argument("report", type=Path, help="DIR/record_report.json of a recording")
    args = parser.parse_args(argv)
    if not args.report.is_file():
        parser.error(f"{args.report}: no such file")
    print(tables(json.loads(args.report.read_text())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
