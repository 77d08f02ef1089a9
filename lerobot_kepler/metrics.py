"""Predictor-free metrics of a feature matrix and the scores of a probe (paper, "Predictor-free
performance metrics"). Every function takes numpy arrays, rows = samples.

Definitions (the paper cites these but does not spell all of them out; these are the choices):

- `r2_score`: per target column, 1 - SSE/SST on the scored rows (SST around the scored rows' own
  mean), averaged uniformly over the columns that vary on those rows (scikit-learn's
  "uniform_average"; a constant column has no defined R^2 and is skipped).
- `rankme`: Garrido et al. 2023. p_k = s_k / sum(s) + eps over the singular values s of the
  (uncentred) feature matrix; RankMe = exp(-sum p_k log p_k), within [1, dim].
- `lda_effective_rank` (the paper's R_LDA): LiDAR-style (Thilak et al. 2023). Classes are views of
  one sample; here a class is a run of `window` consecutive frames of one episode (same-scene
  temporal neighbours, `temporal_classes`). S_b = covariance of the class means (weighted by
  class size), S_w = pooled within-class covariance + delta * I with
  delta = `delta_rel` * trace(S_w) / dim (scale-free). R_LDA = exp(entropy) of the normalised
  eigenvalues (clamped >= 0) of S_w^{-1/2} S_b S_w^{-1/2}.
- `distance_correlation` (the paper's d_corr): Spearman rho between the Euclidean distances of
  sampled pairs of rows in feature space and in standardised target space.
- `alignment` / `uniformity`: Wang & Isola 2020 on L2-normalised features, alpha = 2, t = 2.
- `auroc`: scikit-learn's roc_auc_score (= Mann-Whitney U / (n_pos * n_neg), ties averaged).
- `ridge_probe`: the paper's linear probe, scikit-learn `Pipeline(StandardScaler, Ridge(alpha=10))`.
  It lives here, below training and evaluation, because both read latents with it: the evaluation's
  probes (evaluation/probes.py) and the trainer's per-epoch health log (training/health.py).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import spearmanr
from sklearn import metrics as sk_metrics
from sklearn.linear_model import Ridge
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler

RANKME_EPS = 1e-7
RIDGE_ALPHA = 10.0  # the paper's probe (Experiments, "Robot-state recovery")


def ridge_probe(alpha: float = RIDGE_ALPHA) -> Pipeline:
    """The paper's linear probe (features standardised, unpenalised intercept): fit([N, D], [N, T]),
    then predict([M, D]) -> [M, T]. sklearn's cholesky solver takes the dual (kernel) form itself
    when features outnumber rows."""
    return make_pipeline(StandardScaler(), Ridge(alpha=alpha))


def _matrix(x, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"{name} must be a non-empty [N, D] matrix, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} holds non-finite values")
    return x


def r2_per_column(y_true, y_pred) -> np.ndarray:
    """[N, T] targets and predictions -> [T] R^2 (scikit-learn's, NaN where the column is constant
    on these rows: sklearn would score such a column 0 or 1, which is not an R^2)."""
    y_true, y_pred = _matrix(y_true, "y_true"), _matrix(y_pred, "y_pred")
    if y_true.shape != y_pred.shape:
        raise ValueError(f"y_true {y_true.shape} and y_pred {y_pred.shape} differ in shape")
    varies = ((y_true - y_true.mean(0)) ** 2).sum(0) > 1e-12 * len(y_true)
    out = np.full(y_true.shape[1], np.nan)
    if varies.any():
        out[varies] = sk_metrics.r2_score(y_true[:, varies], y_pred[:, varies], multioutput="raw_values")
    return out


def r2_score(y_true, y_pred) -> float:
    """Uniform average of `r2_per_column` over the columns that vary (NaN if none does)."""
    per_column = r2_per_column(y_true, y_pred)
    return float(np.nanmean(per_column)) if np.isfinite(per_column).any() else float("nan")


def singular_values(z) -> np.ndarray:
    """[N, D] -> singular values, descending [min(N, D)]."""
    return np.linalg.svd(_matrix(z, "features"), compute_uv=False)


def rankme(z, eps: float = RANKME_EPS) -> float:
    """Effective rank exp(H(p)), p = s / sum(s) + eps (Garrido et al. 2023). [N, D] -> float in [1, D]."""
    s = singular_values(z)
    p = s / max(s.sum(), np.finfo(float).tiny) + eps
    return float(np.exp(-(p * np.log(p)).sum()))


def temporal_classes(episode_index, frame_index, window: int = 4) -> np.ndarray:
    """Class label per row: rows of one episode whose frame_index falls in the same block of
    `window` consecutive frames are views of one class (same-scene temporal neighbours).
    episode_index: [N] labels of any type; frame_index: [N] int -> [N] int."""
    episode = np.unique(np.asarray(episode_index), return_inverse=True)[1].reshape(-1)  # any labels
    keys = np.stack([episode, np.asarray(frame_index).astype(np.int64) // window], 1)
    return np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1)


def lda_effective_rank(z, classes, delta_rel: float = 1e-4) -> float:
    """R_LDA of [N, D] features with [N] class labels (see module docstring). Classes of one row are
    dropped (no within-class spread); needs at least two classes of two rows."""
    z = _matrix(z, "features")
    classes = np.asarray(classes)
    labels, inverse, counts = np.unique(classes, return_inverse=True, return_counts=True)
    keep = counts[inverse] >= 2
    z, inverse = z[keep], inverse[keep]
    if (counts >= 2).sum() < 2:
        raise ValueError("R_LDA needs at least two classes with two or more rows each")
    n, dim = z.shape
    sums = np.zeros((len(labels), dim))
    np.add.at(sums, inverse, z)
    sizes = np.bincount(inverse, minlength=len(labels)).astype(float)
    present = sizes > 0
    means = sums[present] / sizes[present, None]
    centred_means = means - z.mean(0)
    s_between = (centred_means * sizes[present, None]).T @ centred_means / n
    within = z - (sums / np.maximum(sizes, 1)[:, None])[inverse]
    s_within = within.T @ within / n
    s_within += delta_rel * max(np.trace(s_within) / dim, 1e-12) * np.eye(dim)
    evals, evecs = np.linalg.eigh(s_within)
    inv_sqrt = (evecs / np.sqrt(np.maximum(evals, 1e-300))) @ evecs.T
    lam = np.clip(np.linalg.eigvalsh(inv_sqrt @ s_between @ inv_sqrt), 0.0, None)
    p = lam / max(lam.sum(), np.finfo(float).tiny)
    p = p[p > 0]
    return float(np.exp(-(p * np.log(p)).sum()))


def sample_pairs(n: int, n_pairs: int, seed: int = 0) -> np.ndarray:
    """[n_pairs, 2] index pairs i != j drawn uniformly with replacement (deterministic in seed)."""
    if n < 2:
        raise ValueError(f"need at least two rows to sample pairs, got {n}")
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n, n_pairs)
    j = (i + rng.integers(1, n, n_pairs)) % n  # uniform over j != i
    return np.stack([i, j], 1)


def standardise(y) -> np.ndarray:
    """Columns to zero mean, unit std (constant columns become 0): sklearn's StandardScaler."""
    return StandardScaler().fit_transform(_matrix(y, "targets"))


def distance_correlation(z, y, n_pairs: int = 20_000, seed: int = 0, pairs=None, with_p: bool = False):
    """Spearman rho between ||z_i - z_j|| and ||y~_i - y~_j|| (y~ = standardised targets) over
    sampled pairs (the paper's d_corr). z [N, D], y [N, T] -> float, or (rho, Spearman p) with_p."""
    z, y = _matrix(z, "features"), standardise(y)
    if len(z) != len(y):
        raise ValueError(f"features ({len(z)} rows) and targets ({len(y)} rows) differ in length")
    pairs = sample_pairs(len(z), n_pairs, seed) if pairs is None else pairs
    dz = np.linalg.norm(z[pairs[:, 0]] - z[pairs[:, 1]], axis=1)
    dy = np.linalg.norm(y[pairs[:, 0]] - y[pairs[:, 1]], axis=1)
    if np.ptp(dz) == 0 or np.ptp(dy) == 0:
        return (float("nan"), float("nan")) if with_p else float("nan")
    result = spearmanr(dz, dy)
    return (float(result.statistic), float(result.pvalue)) if with_p else float(result.statistic)


def _unit(z) -> np.ndarray:
    z = _matrix(z, "features")
    return z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)


def alignment(z_a, z_b) -> float:
    """E ||f(x) - f(y)||^2 over positive pairs (rows of z_a and z_b), features L2-normalised."""
    return float(((_unit(z_a) - _unit(z_b)) ** 2).sum(1).mean())


def uniformity(z, n_pairs: int = 20_000, seed: int = 0) -> float:
    """log E exp(-2 ||f(x) - f(y)||^2) over sampled pairs of distinct rows, features L2-normalised."""
    u = _unit(z)
    pairs = sample_pairs(len(u), n_pairs, seed)
    sq = ((u[pairs[:, 0]] - u[pairs[:, 1]]) ** 2).sum(1)
    return float(np.log(np.mean(np.exp(-2.0 * sq))))


def temporal_neighbour_pairs(episode_index, frame_index) -> np.ndarray:
    """[P, 2] row pairs (i, j) where j is the next frame of i's episode (positives for `alignment`)."""
    episode_index = np.unique(np.asarray(episode_index), return_inverse=True)[1].reshape(-1)
    frame_index = np.asarray(frame_index)
    order = np.lexsort((frame_index, episode_index))
    same = episode_index[order[1:]] == episode_index[order[:-1]]
    return np.stack([order[:-1][same], order[1:][same]], 1)


def auroc(labels, scores) -> float:
    """Area under the ROC curve of scores for binary labels (1 = positive): sklearn's roc_auc_score,
    NaN when one class is absent (sklearn raises)."""
    labels = np.asarray(labels).astype(bool)
    if labels.all() or not labels.any():
        return float("nan")
    return float(sk_metrics.roc_auc_score(labels, np.asarray(scores, dtype=np.float64)))
