"""The paper's secondary latent-geometry probes (Appendix "Secondary ablations"): triplet accuracy and
probe-based state retrieval, on one robot's held-out rows.

Triplet probe: anchor a, positive p = the same scene's nearest tick, negatives laddered by how far
they are from the anchor (TIERS, nearest first):

    same_scene_far   the same scene, at least `far` ticks away
    same_group       another scene of the anchor's (cfg, task, user) group
    same_task        another group with the anchor's task
    other_task       a frame of another task

`n_triplets` anchors are drawn (with replacement) among those with a candidate, each with one random
negative. accuracy = mean over triplets of [d(a, p) < d(a, n)] (Euclidean; a tie counts 1/2): 0.5 is chance, and
a feature that keeps time and scene identity passes every tier. A tier without candidates is skipped.

State retrieval: a ridge probe (metrics.ridge_probe) fit on train rows predicts the target (the
paper: end-effector state) of every held-out frame; each held-out frame queries the pool of held-out
frames, ranked by the distance between its predicted state and their true states (channels scaled by
the train rows' std). R@k = the fraction of queries whose own frame is among the k nearest. Chance is
k / pool size. This reading of "rank held-out candidates by predicted end-effector state" is ours: the
paper gives no more detail.
"""

from __future__ import annotations

import re

import numpy as np

from lerobot_kepler.metrics import ridge_probe

TIERS = ("same_scene_far", "same_group", "same_task", "other_task")
FAR_TICKS = 8  # "temporally distant": at least this many frames from the anchor
N_TRIPLETS = 2000  # per tier
MAX_DRAWS = 5  # anchor draws per wanted triplet before a sparse tier gives up (anchors without a candidate)
RECALL_AT = (1, 10)
_TASK = re.compile(r"task(\d+)")


def task_of(groups: np.ndarray) -> np.ndarray:
    """[N] group labels ("rh20t_cfg3:cfg3/task5/user1") -> [N] task labels (the whole group when it
    names no task: every group then counts as its own task)."""
    return np.array([m.group(1) if (m := _TASK.search(str(g))) else str(g) for g in groups])


def _positives(scene: np.ndarray, tick: np.ndarray) -> np.ndarray:
    """[N] index of each row's nearest other tick in its scene (-1 for a scene of one frame)."""
    out = np.full(len(scene), -1)
    for s in np.unique(scene):
        rows = np.flatnonzero(scene == s)
        if len(rows) < 2:
            continue
        gap = np.abs(tick[rows][:, None] - tick[rows][None, :]).astype(float)
        np.fill_diagonal(gap, np.inf)
        out[rows] = rows[gap.argmin(1)]
    return out


def _candidates(tier: str, i: int, scene, tick, group, task) -> np.ndarray:
    if tier == "same_scene_far":
        return np.flatnonzero((scene == scene[i]) & (np.abs(tick - tick[i]) >= FAR_TICKS))
    if tier == "same_group":
        return np.flatnonzero((group == group[i]) & (scene != scene[i]))
    if tier == "same_task":
        return np.flatnonzero((task == task[i]) & (group != group[i]))
    return np.flatnonzero(task != task[i])


def triplet_accuracy(x: np.ndarray, scene, tick, group, n_triplets: int = N_TRIPLETS, seed: int = 0) -> dict[str, tuple[float, int]]:
    """x [N, D] features of one robot's held-out rows with their scene, tick and group [N] ->
    {tier: (accuracy, number of triplets)} for the tiers that have candidates."""
    x = np.asarray(x, dtype=np.float64)
    scene, tick, group = np.asarray(scene), np.asarray(tick), np.asarray(group)
    task = task_of(group)
    positive = _positives(scene, tick)
    anchors = np.flatnonzero(positive >= 0)
    rng = np.random.default_rng(seed)
    out = {}
    for tier in TIERS:
        triplets = []
        for i in rng.choice(anchors, MAX_DRAWS * n_triplets) if len(anchors) else ():  # pools built per draw: O(N) memory
            pool = _candidates(tier, i, scene, tick, group, task)
            if len(pool):
                triplets.append((i, positive[i], rng.choice(pool)))
                if len(triplets) == n_triplets:
                    break
        if triplets:
            a, p, n = np.array(triplets).T
            d_pos, d_neg = np.linalg.norm(x[a] - x[p], axis=1), np.linalg.norm(x[a] - x[n], axis=1)
            out[tier] = (float(np.mean((d_pos < d_neg) + 0.5 * (d_pos == d_neg))), len(triplets))
    return out


def retrieval_recall(x_train, y_train, x_held, y_held, ks=RECALL_AT, chunk: int = 1024) -> dict[int, float]:
    """Ridge probe x -> y fit on train rows; {k: R@k} of held-out queries against the held-out pool."""
    y_train = np.asarray(y_train, dtype=np.float64).reshape(len(y_train), -1)
    y_held = np.asarray(y_held, dtype=np.float64).reshape(len(y_held), -1)
    scale = y_train.std(0)
    scale = np.where(scale > 0, scale, 1.0)
    pred = ridge_probe().fit(x_train, y_train).predict(x_held).reshape(len(y_held), -1) / scale
    truth = y_held / scale
    ranks = np.empty(len(truth), dtype=np.int64)
    for start in range(0, len(truth), chunk):
        q = pred[start : start + chunk]
        d = ((q[:, None, :] - truth[None, :, :]) ** 2).sum(-1)  # [chunk, pool]
        own = d[np.arange(len(q)), np.arange(start, start + len(q))]
        ranks[start : start + len(q)] = (d < own[:, None]).sum(1)  # candidates strictly closer than the query's own frame
    return {k: float(np.mean(ranks < k)) for k in ks}
