"""`python -m converters.robosuite.plot DIR --episode 0 --out ft_at_contact.png`: the wrist force of one
episode per task, at 100 Hz from the ee window, with the frames in contact shaded.

DIR is a recording's output folder; one panel per dataset DIR/<arm>_<task>/ of `--arm` (default panda). The
force is |F| of the zeroed F/T (env_plugin/lerobot_env_kepler/robosuite_wrench.py) of every filled window row, at its own time
(tick time + dt); the shading marks the ticks whose `tool_contact` flag is set.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from lerobot_kepler.cli_args import ArgumentParser, non_negative_int, run_cli

# Only light modules above: LeRobot, robosuite's task list and matplotlib load where a figure is drawn.

PROG = "python -m converters.robosuite.plot"


def episode_force(root: Path, episode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(sample times s [n], |F| N [n], tick times s [m], contact [m] bool) of one episode of a dataset."""
    from lerobot.datasets import LeRobotDataset

    from converters.robosuite.episode import CONTACT_COLUMN
    from lerobot_kepler.spec import features as kf

    table = LeRobotDataset(f"local/{root.name}", root=root, video_backend="pyav").hf_dataset.with_format("numpy")
    rows = table.filter(lambda e: e == episode, input_columns="episode_index")[:]
    if not len(rows["index"]):
        raise ValueError(f"{root}: no episode {episode}")
    tick = np.asarray(rows[kf.SOURCE_TIMESTAMP_MS], np.float64).reshape(-1) / 1000
    window, mask = np.asarray(rows[kf.EE_WINDOW]), np.asarray(rows[kf.EE_WINDOW_MASK]).astype(bool)
    times = tick[:, None] + np.asarray(rows[kf.EE_WINDOW_DT_MS]) / 1000
    force = np.linalg.norm(window[..., :3], axis=-1)
    return times[mask], force[mask], tick, np.asarray(rows[CONTACT_COLUMN]).reshape(-1).astype(bool)


def plot(out_dir: Path, arm: str, episode: int, path: Path) -> Path:
    from lerobot_env_kepler.robosuite_sim import TASKS
    from lerobot_kepler.plotting import plt

    roots = [out_dir / f"{arm}_{t.lower()}" for t in TASKS if (out_dir / f"{arm}_{t.lower()}").is_dir()]
    if not roots:
        raise ValueError(f"{out_dir}: no dataset of arm {arm!r} (folders {arm}_lift, {arm}_door, {arm}_wipe)")
    fig, axes = plt.subplots(len(roots), 1, figsize=(7, 2.2 * len(roots)), squeeze=False)
    for ax, root in zip(axes[:, 0], roots):
        t, f, tick, contact = episode_force(root, episode)
        step = np.median(np.diff(tick)) if len(tick) > 1 else 0.1
        for t0 in tick[contact]:
            ax.axvspan(t0, t0 + step, color="tab:orange", alpha=0.2, lw=0)
        ax.plot(t, f, lw=0.8, color="tab:blue")
        ax.set_title(f"{root.name}, episode {episode} (shaded: tool in contact)", fontsize=9)
        ax.set_ylabel("|F| (N)")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog=PROG, description=__doc__)
    parser.add_argument("out_dir", help="a recording's output folder")
    parser.add_argument("--arm", default="panda", help="arm folder prefix: panda, ur5e, iiwa, kinova3")
    parser.add_argument("--episode", type=non_negative_int, default=0, help="episode index plotted in each dataset")
    parser.add_argument("--out", default="ft_at_contact.png", help="PNG file")
    args = parser.parse_args(argv)
    return run_cli(PROG, lambda: print(plot(Path(args.out_dir), args.arm, args.episode, Path(args.out))))


if __name__ == "__main__":
    sys.exit(main())
