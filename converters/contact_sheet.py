"""A contact sheet of converted datasets: a few frames of each with the state stored beside them.

    python -m converters.contact_sheet --dataset <converted root or dataset folder> --out sheet.png

For eyeballing a conversion: the picture and its joints, gripper width and force should agree.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lerobot_kepler.cli_args import ArgumentParser, positive_int

# Only light modules above: LeRobot, torch and matplotlib load where a sheet is drawn.


def _caption(item: dict, robot_type: str) -> str:
    from lerobot_kepler.spec import features as kf

    state = item[kf.STATE].numpy()
    force = np.linalg.norm(item[kf.FORCE_TORQUE].numpy()[:3])
    joints = " ".join(f"{q:+.2f}" for q in state[:7])
    return f"{robot_type} ep{int(item['episode_index'])} t={int(item[kf.SOURCE_TIMESTAMP_MS].reshape(-1)[0])}\nq: {joints}\ngrip {state[7] * 1000:.0f} mm  |F| {force:.1f} N"


def contact_sheet(path: Path, out: Path, frames_per_dataset: int = 4) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_kepler.data.datasets import find_datasets
    from lerobot_kepler.plotting import plt
    from lerobot_kepler.spec import features as kf

    folders = find_datasets([path])
    fig, axes = plt.subplots(len(folders), frames_per_dataset, figsize=(3.2 * frames_per_dataset, 3.0 * len(folders)), squeeze=False)
    for row, folder in zip(axes, folders):
        dataset = LeRobotDataset(folder.name, root=folder, video_backend="pyav")
        robot_type = json.loads((folder / "meta" / "info.json").read_text()).get("robot_type", "?")
        picks = np.linspace(0, len(dataset) - 1, frames_per_dataset).round().astype(int)
        for ax, index in zip(row, picks):
            item = dataset[int(index)]
            ax.imshow(item[kf.IMAGE].permute(1, 2, 0).numpy())
            ax.set_title(_caption(item, robot_type), fontsize=6.5, loc="left")
            ax.axis("off")
        row[0].text(-0.08, 0.5, folder.name, transform=row[0].transAxes, rotation=90, va="center", ha="right", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = ArgumentParser(prog="python -m converters.contact_sheet", description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, required=True, help="converted root or one dataset folder")
    parser.add_argument("--out", type=Path, required=True, help="PNG file")
    parser.add_argument("--frames", type=positive_int, default=4, help="frames shown per dataset")
    args = parser.parse_args(argv)
    print(contact_sheet(args.dataset, args.out, args.frames))


if __name__ == "__main__":
    main()
