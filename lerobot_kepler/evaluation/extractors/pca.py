"""PCA-d of PT-ViT: the compression control, derived from the frozen backbone's pooled tokens.

`pca<d>` in `--features` (the paper's `pca256`, or e.g. `pca64` on a 192-wide ViT-Tiny) projects PT-ViT
onto its top d principal directions, fit on the train rows only. It is a control for the fuser's
*compression* only when d is below the backbone width: a PCA as wide as its input is a full-rank rotation,
which after the probe's standardisation whitens the features instead of compressing them, so that width is
refused when the features are parsed (before any extraction).
"""

from __future__ import annotations

import re

import numpy as np
from sklearn.decomposition import PCA

PCA_KIND = re.compile(r"pca(\d+)")
ROLE = "pca"  # every pca<d> feature's role in the report (row order, pair factors, determinism)


def pca_width(kind: str) -> int | None:
    """"pca64" -> 64; anything else -> None."""
    match = PCA_KIND.fullmatch(kind)
    return int(match.group(1)) if match else None


def role(feature: str) -> str:
    """A feature's role for the report: "pca" for any pca<d>, else its name before the first '.'."""
    head = feature.split(".")[0]
    return ROLE if pca_width(head) else head


def check_width(entry: str, width: int, input_width: int) -> None:
    """One-line refusal of a PCA that does not compress its `input_width`-d input."""
    if not 1 <= width < input_width:
        raise ValueError(f"feature {entry!r}: a PCA as wide as its input ({input_width}-d PT-ViT) or wider is a rotation, "
                         f"not a compression control; use pca<d> with 1 <= d < {input_width}, e.g. pca{max(1, input_width // 3)}")


def pca_feature(arrays: list[np.ndarray], train_masks: list[np.ndarray], dim: int) -> tuple[list[np.ndarray], str | None]:
    """Project each dataset's [N_i, D] features onto the top `dim` principal directions of the
    pooled train rows -> [N_i, k] float32. The width clamps to min(dim, n_train - 1), the rank of the
    centred train rows (a direction without train variance would blow up under the probe's
    standardisation); the returned note says so. `dim` >= D is refused (`check_width`)."""
    train = np.concatenate([a[m] for a, m in zip(arrays, train_masks)]).astype(np.float64)
    check_width(f"pca{dim}", dim, train.shape[1])
    k = min(dim, len(train) - 1)
    note = None if k == dim else f"PCA width clamped from {dim} to {k} (n_train={len(train)}, dim={train.shape[1]})"
    pca = PCA(k, svd_solver="full").fit(train)
    return [pca.transform(np.asarray(a, dtype=np.float64)).astype(np.float32) for a in arrays], note
