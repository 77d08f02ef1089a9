"""PNG figures of the probe report (matplotlib, Agg backend; no display needed).

- joint_angles.png: joint angles decoded from z_v by the ridge probe vs actual on each robot's
  held-out rows (angles recovered with atan2 from the predicted sin/cos channels).
- crossmodal_gain.png: ridge R^2 of Kepler z_v against the vision-only control (or PT-ViT when
  no control was given), per robot and target; bars read from the records.
- pca_gripper.png: first two principal components of held-out z_v, coloured by gripper width.
- spectra.png: normalised singular-value spectra of every main feature (held-out rows).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lerobot_kepler.plotting import plt
from lerobot_kepler import metrics
from .experiments import CONTROL, MAIN_ENCODER, main_features
from lerobot_kepler.metrics import ridge_probe
from .scoring import RobotRows
from .targets import joint_angles

MAX_POINTS = 300


def _subsample(n: int, seed: int = 0) -> np.ndarray:
    return np.sort(np.random.default_rng(seed).permutation(n)[:MAX_POINTS])


def _subject(robots: dict[str, RobotRows]) -> str | None:
    names = set().union(*(set(r.features) for r in robots.values()))
    return MAIN_ENCODER if MAIN_ENCODER in names else next(iter(main_features(names)), None)


def joint_angle_figure(path: Path, robots: dict[str, RobotRows], feature: str) -> Path | None:
    panels = [r for r in robots.values() if "motor" in r.targets and feature in r.features and r.dof]
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 4), squeeze=False)
    for ax, rows in zip(axes[0], panels):
        x, y = rows.features[feature][0], rows.targets["motor"]
        pred = ridge_probe().fit(x[rows.train], y[rows.train]).predict(x[rows.held_out])
        true_q, pred_q = joint_angles(y[rows.held_out], rows.dof), joint_angles(pred, rows.dof)
        pick = _subsample(len(true_q))
        for j in range(rows.dof):
            ax.scatter(true_q[pick, j], pred_q[pick, j], s=4, alpha=0.5, label=f"joint {j + 1}")
        ax.plot([-np.pi, np.pi], [-np.pi, np.pi], "k--", lw=0.8)
        ax.set(title=f"{rows.robot}: motor R² {metrics.r2_score(y[rows.held_out], pred):.3f}",
               xlabel="actual angle (rad)", ylabel="predicted angle (rad)")
    axes[0][-1].legend(fontsize=7, markerscale=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def gain_figure(path: Path, records: list[dict]) -> Path | None:
    main = [r for r in records if r.get("experiment") == "main" and r["metric"] == "r2" and r.get("probe") == "ridge"]
    other = CONTROL if any(r["feature"] == CONTROL for r in main) else "ptvit"
    pairs = {}
    for r in main:
        if r["feature"] in (MAIN_ENCODER, other) and r["robot"] != "all":
            pairs.setdefault((r["robot"], r["target"]), {})[r["feature"]] = r["value"]
    keys = sorted(k for k, v in pairs.items() if len(v) == 2)
    if not keys:
        return None
    fig, ax = plt.subplots(figsize=(1.2 * len(keys) + 2, 3.5))
    xs = np.arange(len(keys))
    ax.bar(xs - 0.2, [pairs[k][MAIN_ENCODER] for k in keys], 0.4, label="Kepler z_v")
    ax.bar(xs + 0.2, [pairs[k][other] for k in keys], 0.4, label=other)
    ax.set_xticks(xs, [f"{r}\n{t}" for r, t in keys])
    ax.set(ylabel="ridge R² (held-out)", title="cross-modal gain per robot")
    ax.axhline(0, color="k", lw=0.6)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def pca_figure(path: Path, robots: dict[str, RobotRows], feature: str) -> Path | None:
    panels = [r for r in robots.values() if feature in r.features and "motor" in r.targets]
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.6), squeeze=False)
    for ax, rows in zip(axes[0], panels):
        z = rows.features[feature][0][rows.held_out].astype(np.float64)
        width = rows.targets["motor"][rows.held_out, -1]  # symlog gripper width, the motor target's last column
        _, _, vt = np.linalg.svd(z - z.mean(0), full_matrices=False)
        pc = (z - z.mean(0)) @ vt[:2].T
        points = ax.scatter(pc[:, 0], pc[:, 1], c=width, s=5, cmap="viridis")
        ax.set(title=f"{rows.robot}: PCA of {feature}", xlabel="PC 1", ylabel="PC 2")
        fig.colorbar(points, ax=ax, label="gripper width (symlog mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def spectra_figure(path: Path, robots: dict[str, RobotRows]) -> Path | None:
    fig, ax = plt.subplots(figsize=(5, 3.6))
    drawn = False
    for feature in main_features(set().union(*(set(r.features) for r in robots.values()))):
        held = [r.features[feature][0][r.held_out] for r in robots.values() if feature in r.features]
        s = metrics.singular_values(np.concatenate(held))
        ax.semilogy(np.arange(1, len(s) + 1), s / s.sum(), label=feature)
        drawn = True
    if not drawn:
        plt.close(fig)
        return None
    ax.set(xlabel="index", ylabel="normalised singular value", title="singular-value spectra (held-out)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def make_figures(out: Path, records: list[dict], robots: dict[str, RobotRows]) -> list[Path]:
    feature = _subject(robots)
    made = [
        joint_angle_figure(out / "joint_angles.png", robots, feature) if feature else None,
        gain_figure(out / "crossmodal_gain.png", records),
        pca_figure(out / "pca_gripper.png", robots, feature) if feature else None,
        spectra_figure(out / "spectra.png", robots),
    ]
    return [p for p in made if p is not None]
