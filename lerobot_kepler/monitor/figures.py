"""ROC curves of the invalid-state monitor (matplotlib, Agg backend), with the recipe in the caption."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sklearn.metrics import roc_auc_score, roc_curve

from lerobot_kepler.monitor.surprise import COMBINED, EQ2, HEADLINE
from lerobot_kepler.plotting import plt

CAPTIONS = {
    "out_of_range": "held-out frames with one state stream pushed outside the robot's valid range "
                    "(joints beyond their limits, gripper beyond its stroke, or F/T beyond its observed range)",
    "scene_swap": "held-out frames with the whole state swapped in from another scene of the same robot",
}


# What each monitor score averages (monitor.surprise): the paper's eq. (2) terms, or those and the state-from-frame terms.
SCORE_RECIPES = {
    EQ2: "eq. (2) surprise (the paper's score) = mean over k = v, m, e of ||h_k(z^(\\k)) - EMA target_k||^2 / d",
    COMBINED: "combined surprise (this package's score) = mean of the eq. (2) terms ||h_k(z^(\\k)) - EMA target_k||^2 / d "
                "(k = v, m, e) and ||h_k(z_v) - EMA target_k||^2 / d (k = m, e: state from the frame)",
}


def roc_figure(path: Path, corruption: str, curves: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]],
               score: str = HEADLINE) -> Path | None:
    """curves: (robot, monitor) -> (valid scores, corrupted scores) of `score` (a key of SCORE_RECIPES);
    monitor "kepler" solid, controls dashed."""
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(5.2, 5.0))
    robots = sorted({r for r, _ in curves}, key=lambda r: (r == "all", r))
    colours = dict(zip(robots, plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4))
    for (robot, monitor), (valid, corrupt) in sorted(curves.items()):
        labels = np.r_[np.zeros(len(valid)), np.ones(len(corrupt))]
        scores = np.r_[valid, corrupt]
        fpr, tpr, _ = roc_curve(labels, scores)
        ax.plot(fpr, tpr, color=colours[robot], ls="-" if monitor == "kepler" else "--", lw=2 if robot == "all" else 1.2,
                label=f"{robot}, {'trained' if monitor == 'kepler' else monitor} (AUROC {roc_auc_score(labels, scores):.2f})")
    ax.plot([0, 1], [0, 1], color="0.6", lw=0.8)
    ax.set(xlabel="false-alarm rate (valid frames flagged)", ylabel="detection rate (corrupted frames flagged)",
           title=f"invalid-state monitor ({score}): {corruption}")
    ax.legend(fontsize=7, loc="lower right")
    caption = (f"{SCORE_RECIPES[score]}, in units of each target's variance; vision and state in. "
               f"Positives: {CAPTIONS.get(corruption, corruption)}; negatives: the same frames unchanged. "
               "Dashed: the same monitor on the untrained encoder.")
    fig.text(0.01, 0.01, caption, fontsize=6.5, wrap=True, va="bottom")
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
