"""The training-loss figure (paper, Figure "trainloss") from kepler-train's train_log.jsonl files.

Left: the per-epoch mean of the total objective (prediction + SIGReg terms; log scale), one line per
run (e.g. one per training seed). Right: what the paper reads instead of the loss, the held-out
encoder-only signals the trainer logs per epoch (RankMe of z_v, ridge R^2 of z_v on motor), because a
collapsed latent with a predictor that learned the collapse can score a low loss.
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_kepler.plotting import plt
from lerobot_kepler.engine.checkpoint import LOG_FILE
HEALTH = (("rankme_z_v_heldout", "z_v RankMe (held-out)"), ("r2_z_v_motor_heldout", "z_v ridge R² motor (held-out)"))


def read_log(path: str | Path) -> dict[str, list[float]]:
    """train_log.jsonl -> {"epoch": [...], "loss": [...], and every other numeric key: [...]}, one entry
    per epoch line (a key an epoch lacks is NaN there)."""
    lines = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    keys = sorted({k for line in lines for k, v in line.items() if isinstance(v, (int, float))})
    return {k: [float(line.get(k, float("nan"))) for line in lines] for k in keys}


def find_log(encoder: str | Path) -> Path | None:
    """The train_log.jsonl of a kepler-train run, from its folder or its pretrained_model/."""
    folder = Path(encoder).resolve()
    for candidate in (folder / LOG_FILE, folder.parent / LOG_FILE):
        if candidate.is_file():
            return candidate
    return None


def loss_figure(path: str | Path, logs: dict[str, str | Path]) -> dict[str, dict[str, list[float]]]:
    """Write the figure for `logs` {run label: train_log.jsonl}; returns the curves it drew {label: read_log}."""
    curves = {label: read_log(log) for label, log in logs.items()}
    fig, axes = plt.subplots(1, 1 + len(HEALTH), figsize=(4.2 * (1 + len(HEALTH)), 3.6))
    for label, c in curves.items():
        axes[0].plot(c["epoch"], c["loss"], marker="o", ms=2.5, label=label)
        for ax, (key, _) in zip(axes[1:], HEALTH):
            if key in c:
                ax.plot(c["epoch"], c[key], marker="o", ms=2.5, label=label)
    axes[0].set(yscale="log", xlabel="epoch", ylabel="training loss (per-epoch mean)", title="total objective")
    for ax, (_, title) in zip(axes[1:], HEALTH):
        ax.set(xlabel="epoch", title=title)
    axes[0].legend(fontsize=7)
    fig.text(0.01, 0.01, "Per-epoch mean of the total objective (prediction + SIGReg, weighted as trained; log scale), "
             "beside the held-out encoder-only signals kepler-train logs each epoch (training/health.py). The loss measures "
             "encoder and predictor heads jointly, so encoder quality is read from the right-hand panels.", fontsize=6.5, wrap=True)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return curves
