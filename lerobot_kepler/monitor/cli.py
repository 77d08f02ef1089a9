"""`kepler-monitor`: a trained encoder's cross-modal prediction error as an invalid-state monitor.

    kepler-monitor calibrate --encoder runs/kev01 --dataset out/rh20t --out calib.json --false-alarm-rate 0.01
    kepler-monitor score --encoder runs/kev01 --dataset out/rh20t/rh20t_cfg3 --out scores.csv --calibration calib.json
    kepler-monitor score ... --episode-index 3 7 --stream            # some episodes, one frame at a time
    kepler-monitor evaluate --encoder runs/kev01 --dataset out/rh20t --out monitor_eval

--encoder is a kepler-train output folder or its pretrained_model/ (it must hold monitor.safetensors).
--dataset: converted datasets, or any LeRobot dataset whose robot_type has a Kepler robot schema.
calibrate reads the held-out groups of each dataset only; evaluate corrupts held-out frames and
writes OUT/results.json (records {"corruption", "robot", "metric": "auroc", "value", "ci_low",
"ci_high", ...}), OUT/results.md and OUT/roc_<corruption>.png.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from lerobot_kepler.cli_args import (ArgumentParser, add_device, add_list, check_device, episode_index, existing_path,
                                     non_negative_int, positive_int, run_cli, unit_interval)

# Only light modules above: the monitor (torch, LeRobot, sklearn) is imported once the arguments parse.
PROG = "kepler-monitor"


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="kepler-monitor", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    outputs = {"calibrate": "calibration JSON file", "score": "scores CSV file", "evaluate": "output folder"}
    for name, what in {"calibrate": "per-robot thresholds at a false-alarm rate, from held-out frames",
                       "score": "each frame's surprise scores", "evaluate": "AUROC against corrupted frames"}.items():
        s = sub.add_parser(name, help=what, description=f"kepler-monitor {name}: {what}.")
        s.add_argument("--encoder", required=True, help="kepler-train output folder or its pretrained_model/")
        add_list(s, "--dataset", required=True, metavar="PATH", help="converted dataset folder(s) or folder(s) of them")
        s.add_argument("--out", required=True, help=outputs[name])
        s.add_argument("--overwrite", action="store_true", help="replace an existing output")
        add_device(s, what="the encoder")
    sub.choices["calibrate"].add_argument("--false-alarm-rate", type=unit_interval,
                                          help="target false-alarm rate in (0, 1) (default 0.01)")
    score = sub.choices["score"]
    score.add_argument("--calibration", type=existing_path, help="calibrate's JSON: adds a `flagged` column")
    add_list(score, "--episode-index", item_type=episode_index, metavar="INDEX", help="score these episode indices only")
    score.deprecate("--episodes", "--episode-index")
    score.add_argument("--stream", action="store_true", help="score one frame at a time (constant memory)")
    ev = sub.choices["evaluate"]
    ev.add_argument("--seed", type=non_negative_int, default=0, help="seed of the corruptions and the bootstrap")
    ev.add_argument("--n-boot", type=positive_int, default=500, help="cluster-bootstrap replicates")
    ev.add_argument("--no-control", action="store_true", help="skip the untrained-encoder control")
    return p


def _check_out(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise FileExistsError(f"--out {path}: exists; pass --overwrite to replace it")


def _check_episodes(datasets: list[Path], episodes: list[int] | None) -> None:
    """--episode-index against each dataset's episode count (meta/info.json), before any dataset loads."""
    for root in datasets if episodes else ():
        total = int(json.loads((root / "meta" / "info.json").read_text()).get("total_episodes", 0))
        beyond = sorted({e for e in episodes if e >= total})
        if beyond:
            raise ValueError(f"--episode-index {' '.join(map(str, beyond))}: {root} has {total} episodes (indices 0..{total - 1})")


def check_args(args) -> Path:
    """What needs no data: the encoder folder and its predictor heads, the device, --out outside the inputs,
    the episode indices. Returns the encoder folder."""
    from lerobot_kepler.data.datasets import find_datasets
    from lerobot_kepler.data.outputs import refuse_inside
    from lerobot_kepler.model.predictors import PREDICTORS_CONFIG, PREDICTORS_WEIGHTS
    from lerobot_kepler.monitor.surprise import encoder_folder

    try:
        folder = encoder_folder(args.encoder)
    except FileNotFoundError as err:
        raise FileNotFoundError(f"--encoder {err}") from None
    missing = [name for name in (PREDICTORS_WEIGHTS, PREDICTORS_CONFIG) if not (folder / name).is_file()]
    if missing:
        raise FileNotFoundError(f"--encoder {args.encoder}: {folder} has no {' / '.join(missing)} (the predictor heads and "
                                "EMA target the monitor scores with); kepler-train writes them beside model.safetensors")
    check_device("--device", args.device)
    datasets = find_datasets(args.dataset)
    refuse_inside(args.out, "--out", {"--dataset": args.dataset, "--encoder": [args.encoder]})
    _check_episodes(datasets, getattr(args, "episode_index", None))
    return folder


def _stream_scores(monitor, data, episodes):
    """Frames one at a time through StreamScorer (for a live robot the frames would come from its camera)."""
    import numpy as np
    import pandas as pd

    from lerobot_kepler.data.frames import iter_frames
    from lerobot_kepler.monitor.state_columns import packets, state_columns
    from lerobot_kepler.monitor.score_rows import video_key

    rows = np.arange(len(data)) if episodes is None else np.flatnonzero(np.isin(data.episode_index, episodes))
    columns, scorer, out = state_columns(data), monitor.stream(), []
    for local, images in iter_frames(data.root, video_key(data), data.episode_index[rows], data.columns["timestamp"][rows],
                                     batch_size=1, fps=data.fps):
        row = rows[local[0]]
        packet = {k: v[0] for k, v in packets(columns, np.array([row]), data.robot).items()}
        scores = scorer.step({"rgb": images[0], **packet})
        out.append({"episode_index": int(data.episode_index[row]), "frame_index": int(data.frame_index[row]),
                    **{f"score_{k}": v for k, v in scores.items()}})
    return pd.DataFrame(out)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    return run_cli(PROG, lambda: _run(args))


def _run(args) -> None:
    folder = check_args(args)
    import pandas as pd

    from lerobot_kepler.monitor.api import DEFAULT_FALSE_ALARM_RATE, calibrate, evaluate, load_datasets, score_dataset
    from lerobot_kepler.monitor.surprise import SurpriseMonitor

    out = Path(args.out)
    if args.command == "evaluate":
        records = evaluate(folder, args.dataset, out, seed=args.seed, n_boot=args.n_boot, overwrite=args.overwrite,
                           control=not args.no_control)
        print(json.dumps(records, indent=2))
        return
    _check_out(out, args.overwrite)
    datasets = load_datasets(args.dataset)
    monitor = SurpriseMonitor.from_pretrained(folder, map_location=args.device)
    if args.command == "calibrate":
        rate = DEFAULT_FALSE_ALARM_RATE if args.false_alarm_rate is None else args.false_alarm_rate
        out.write_text(json.dumps(calibrate(monitor, datasets, rate), indent=2) + "\n")
        print(out)
        return
    calibration = json.loads(Path(args.calibration).read_text()) if args.calibration else None
    tables = []
    for data in datasets:
        table = _stream_scores(monitor, data, args.episode_index) if args.stream else score_dataset(monitor, data, args.episode_index, calibration)
        if args.stream and calibration is not None:
            table["flagged"] = table["score_combined"] > calibration["robots"][data.robot.name]["combined"]["threshold"]
        tables.append(table.assign(dataset=data.name))
    pd.concat(tables).to_csv(out, index=False)
    print(out)


if __name__ == "__main__":
    raise SystemExit(main())
