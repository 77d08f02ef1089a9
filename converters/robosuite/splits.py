"""`splits.csv` of robosuite recordings: a group split by scene, so a scene never straddles train and test.

A scene is (task, seed): the seed draws the layout (robosuite's env rng: cube, door or dirt placement) and the
script's waypoints (episode.script_rng), and every arm records the same scene. So the group key is

    key = "robosuite/{task}/seed{seed}"   (no arm in it: the four arms' episodes of a scene form one group)

and the group is "test" when the project's split hash u(key) < 0.3, "val" when 0.3 <= u < 0.45, else "train"
(lerobot_kepler.spec.split_hash, the rule of the RH20T converter's group split, converters/rh20t/splits.py). A group's split depends on
its key only: it never changes when arms, tasks or seeds are added. The file is an episode split
(converters.episode_splits), which the Kepler tools read with group_key as the bootstrap's cluster.
"""

from __future__ import annotations

import pandas as pd

from lerobot_kepler.spec.split_hash import split_of_hash, unit_hash

COLUMNS = ["dataset", "robot", "task", "episode_index", "seed", "group_key", "split", "hash_u"]


def group_key(task: str, seed: int) -> str:
    return f"robosuite/{task}/seed{int(seed)}"


def split_of(task: str, seed: int) -> str:
    return split_of_hash(unit_hash(group_key(task, seed)))


def splits_table(dataset: str, robot: str, task: str, seeds: list[int]) -> pd.DataFrame:
    """Rows of one dataset: episode i was recorded from seeds[i]."""
    keys = [group_key(task, s) for s in seeds]
    return pd.DataFrame({"dataset": dataset, "robot": robot, "task": task, "episode_index": range(len(seeds)),
                         "seed": seeds, "group_key": keys, "split": [split_of(task, s) for s in seeds],
                         "hash_u": [unit_hash(k) for k in keys]}, columns=COLUMNS)
