"""What the converter refuses before any work, and how it keeps earlier conversions of the same --out.

- `check_options`: --src is a folder, --out is (or can be) a writable folder outside --src, counts are >= 1,
  and --out's splits.csv, if any, is not another tool's (an episode split, whose rows the rewrite would drop).
- `check_configs`: the source holds scenes, and every asked-for configuration among them.
- `refuse_replacing`: a finished `<out>/rh20t_cfgN` made from other inputs (another source, other
  files, another --fps or --encoder) is replaced only with `overwrite=True` (`--overwrite`).
- `recorded_configs`: the configurations whose records are in `<out>` (finished datasets and
  empty-conversion records), so the report of a `--configs 2` run still lists cfg1's scenes.
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path

from converters.rh20t.configs import parse_scene_name
from converters.rh20t.scenes import find_scenes
from lerobot_kepler.data.outputs import refuse_inside

CONVERSION_META = "meta/rh20t_conversion.json"
_RECORD = re.compile(r"^(?:rh20t_cfg(\d+)|\.rh20t_cfg(\d+)\.empty\.json)$")


def check_options(src: Path, out: Path, fps: int, workers: int) -> None:
    """ValueError / FileNotFoundError / PermissionError naming the bad argument."""
    for name, value in (("fps", fps), ("workers", workers)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: RH20T source folder not found" if not src.exists() else f"{src}: not a folder")
    refuse_inside(out, "--out", {"--src": [src]})  # the datasets would land among the scenes they are read from
    existing = out
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise NotADirectoryError(f"{existing}: is a file, so --out {out} cannot be a folder")
    split = out / "splits.csv"
    if split.is_file() and "dataset" in split.read_text().split("\n", 1)[0].strip().split(","):
        raise ValueError(f"{split}: another tool's split file (an episode split, e.g. recorded MetaWorld demonstrations'); "
                         "converting here would replace its rows: use another --out")
    try:  # os.access says yes to root even on an immutable folder: try a real write
        tempfile.TemporaryFile(dir=existing).close()
    except OSError as err:
        raise PermissionError(f"{out}: output folder is not writable ({err.strerror}: {existing})") from err


def check_configs(src: Path, wanted: list[int] | None) -> None:
    """ValueError when `src` holds no scene folder, or none of an asked-for configuration."""
    scenes = find_scenes(src)
    if not scenes:
        raise ValueError(f"{src}: no RH20T scene folders (task_TTTT_user_UUUU_scene_SSSS_cfg_CCCC) found")
    found = sorted({parse_scene_name(p.name)["cfg"] for p in scenes})
    missing = sorted(set(wanted or ()) - set(found))
    if missing:
        raise ValueError(f"--configs {' '.join(map(str, missing))}: no scenes of these configurations in {src} "
                         f"(it has configurations {','.join(map(str, found))})")


def _scene_names(record: dict) -> list[str]:
    return [s["scene"] for s in record.get("scenes", [])]


def refuse_replacing(out: Path, planned: dict[int, tuple[str, list[str]]], overwrite: bool) -> None:
    """planned: {cfg: (input fingerprint, scene names)}. FileExistsError when a finished dataset of
    `out` was made from other inputs and `overwrite` is False."""
    if overwrite:
        return
    for cfg, (fingerprint, names) in planned.items():
        final = out / f"rh20t_cfg{cfg}"
        if not final.exists():
            continue
        meta = final / CONVERSION_META
        try:
            record = json.loads(meta.read_text())
        except (OSError, ValueError):
            why = f"it has no readable {CONVERSION_META}, so it was not made by this converter"
        else:
            if record.get("fingerprint") == fingerprint:
                continue
            old = _scene_names(record)
            if old != names:
                why = (f"it was made from {len(old)} scene(s) ({', '.join(old[:2])}{', ...' if len(old) > 2 else ''}), "
                       f"the source now gives {len(names)} ({', '.join(names[:2])}{', ...' if len(names) > 2 else ''})")
            else:
                why = "it was made from the same scenes but other files, --fps or --encoder"
        raise FileExistsError(f"{final}: a finished dataset made from other inputs ({why}); "
                              "pass --overwrite to replace it, or choose another --out")


def recorded_configs(out: Path) -> list[int]:
    """Configurations with a finished dataset or an empty-conversion record in `out`."""
    found = set()
    for path in out.iterdir() if out.is_dir() else ():
        match = _RECORD.match(path.name)
        if match and (match.group(2) or (path / CONVERSION_META).is_file()):
            found.add(int(match.group(1) or match.group(2)))
    return sorted(found)

