"""What a simulator recorder keeps in its output folder besides the datasets: OUT/record_report.json and the
marks of datasets being written, and the plan of what a (re)run records.

A recorder (converters.metaworld: one dataset per task; converters.robosuite: one per arm and task) writes
OUT/<name>/ per dataset and lists each under `items` in the report, one entry per name (its `key` field) with
the settings it was recorded with (`config`). OUT/.recording_<name> marks a dataset being written: a rerun
finds the mark left by an interrupted or failed run and records that dataset again; a finished one recorded
with the same settings is kept, with other settings refused before any work unless --overwrite. The report is
rewritten atomically (temp file + rename) after each dataset, under OUT's writer lock held by the caller.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

logger = logging.getLogger(__name__)

REPORT = "record_report.json"


def mark(out: Path, name: str) -> Path:
    return Path(out) / f".recording_{name}"


def read_report(out: Path, items: str, header: dict) -> dict:
    """OUT/record_report.json, or an empty one (`header`, no `items`, no splits); a damaged file is named."""
    path = Path(out) / REPORT
    if not path.is_file():
        return {**header, items: [], "splits": {}}
    try:
        report = json.loads(path.read_text())
        if not isinstance(report.get(items), list):
            raise ValueError(f"no list of {items}")
    except ValueError as err:
        raise ValueError(f"{path}: empty or broken record report ({err}); remove it (and what it lists) to record afresh") from None
    return report


def plan(out: Path, names: list[str], entries: dict[str, dict], settings: dict, overwrite: bool) -> list[str]:
    """The names to record: those without a dataset, one left unfinished (its mark), and with `overwrite` every
    one. A finished one recorded with `settings` is kept; with other settings (or by another writer: not in
    `entries`, the report's entries by name) it is refused before any work."""
    todo = []
    for name in names:
        root = Path(out) / name
        if not root.exists() or overwrite:
            todo.append(name)
        elif mark(out, name).exists():
            logger.warning("WARNING: %s: left unfinished by an earlier run; recording it again", root)
            todo.append(name)
        elif (old := entries.get(name, {}).get("config")) != settings:
            if old is None:
                why = f"not listed in {Path(out) / REPORT}"
            else:
                why = "recorded with " + ", ".join(f"--{k.replace('_', '-')} {old.get(k)} (now {v})"
                                                   for k, v in settings.items() if old.get(k) != v)
            raise FileExistsError(f"{root}: already exists, {why}; pass --overwrite to replace it")
        else:
            logger.info("%s: already recorded with these settings; kept", root)
    return todo


def merge_report(out: Path, items: str, key: str, entry: dict, header: dict, splits) -> dict:
    """Replace `entry`'s item (same `key`) in OUT/record_report.json, keep the others in their place, and set
    the episode counts per split of `splits` (the merged splits.csv table); atomic."""
    report = read_report(out, items, header)
    kept = [e for e in report[items] if e[key] != entry[key]]
    at = next((i for i, e in enumerate(report[items]) if e[key] == entry[key]), len(kept))
    kept.insert(at, entry)
    report = {**header, items: kept, "splits": {k: int(v) for k, v in splits.groupby("split").size().items()}}
    tmp = Path(out) / (REPORT + ".tmp")
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, Path(out) / REPORT)
    return report
