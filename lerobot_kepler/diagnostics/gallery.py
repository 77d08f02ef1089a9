"""The README gallery: monitor ROC curves, attention overlay, patch PCA and decodes of one trained encoder.

    write_gallery("demo_out/train", ["demo_out/lerobot"], "demo_out/gallery")

Runs `kepler-monitor evaluate` on every given dataset and `kepler-diagnose` on the first dataset of
`diagnose_robot` (else of any robot) that has both train and held-out rows, then collects the PNGs and a
gallery.md holding the monitor table, the decoder scores and the figure links.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from lerobot_kepler.data.datasets import find_datasets
from lerobot_kepler.diagnostics.api import diagnose
from lerobot_kepler.monitor.api import evaluate, load_datasets, results_table

FIGURES = {"monitor/roc_out_of_range.png": "Monitor ROC, out-of-range state (eq. (2) score)",
           "monitor/roc_scene_swap.png": "Monitor ROC, scene-swapped state (eq. (2) score)",
           "monitor/roc_scene_swap_combined.png": "Monitor ROC, scene-swapped state (combined score)",
           "diagnostics/attention.png": "Fuser cross-attention beside backbone CLS attention",
           "diagnostics/patch_pca.png": "Patch-feature PCA", "diagnostics/pca_gripper.png": "PCA of z_v by gripper width",
           "diagnostics/decodes.png": "Frames redrawn from z_v and from the state-only latent",
           "diagnostics/training_loss.png": "Training loss beside the held-out z_v RankMe and ridge R²"}


def write_gallery(encoder: str | Path, datasets, out: str | Path, diagnose_robot: str | None = None, decoder_epochs: int = 40,
                  n_boot: int = 300, progress: bool = True) -> Path:
    """Write `out`/gallery.md and its PNGs (replacing a previous gallery in `out`); returns gallery.md."""
    out = Path(out)
    shutil.rmtree(out, ignore_errors=True)
    loaded = load_datasets(datasets)
    records = evaluate(encoder, loaded, out / "monitor", n_boot=n_boot, progress=progress)
    candidates = [d for d in loaded if d.held_out.any() and (~d.held_out).any()]
    if not candidates:
        raise ValueError(f"no dataset with both train and held-out rows in {datasets}")
    # The preferred robot first; any other robot rather than no diagnostics at all.
    candidates.sort(key=lambda d: d.robot_type != diagnose_robot)
    shown = candidates[0]
    diag = diagnose(encoder, shown.root, out / "diagnostics", decoder_epochs=decoder_epochs, progress=progress)
    lines = ["# Kepler encoder gallery", "", f"Encoder: `{encoder}`; datasets: {', '.join(f'`{p}`' for p in find_datasets(datasets))}.", "",
             "## Invalid-state monitor (held-out frames; AUROC with 95% cluster-bootstrap interval)", "", results_table(records),
             f"## Diagnostics on `{shown.name}` ({shown.robot_type})", "", "Decoder probe on held-out rows (PSNR dB / SSIM; shuffled-latent control):", ""]
    for latent, s in diag["decoder"].items():
        lines.append(f"- {latent}: {s['psnr']:.2f} / {s['ssim']:.3f} (control {s['control']['psnr']:.2f} / {s['control']['ssim']:.3f})")
    lines.append("")
    # the register checks and patch sharpness tables, without diagnostics.md's own title
    lines += [line for line in (out / "diagnostics" / "diagnostics.md").read_text().splitlines() if not line.startswith("# ")] + [""]
    for rel, title in FIGURES.items():
        if (out / rel).is_file():
            lines += [f"### {title}", "", f"![{title}]({rel})", ""]
    (out / "gallery.json").write_text(json.dumps({"monitor": records, "decoder": diag["decoder"]}, indent=2) + "\n")
    (out / "gallery.md").write_text("\n".join(lines))
    return out / "gallery.md"
