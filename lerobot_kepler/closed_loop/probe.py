"""The probe before closed loop, its arithmetic: the held-out R^2 of scene targets read linearly from features.

The ridge probe is the project's (metrics.ridge_probe: standardised features, Ridge), fit on the train
episodes with its penalty chosen among ALPHAS by GroupKFold cross-validation over the train episodes only
(GridSearchCV); the held-out episodes are scored. Intervals: the cluster bootstrap over held-out episodes
(lerobot_kepler.bootstrap, one stream per call, so every feature sees the same resamples), and per feature
other than pixels the paired difference feature - pixels on those resamples. What the features and targets
are in the study, and the stage that writes them, is probe_stage's.
"""

from __future__ import annotations

import numpy as np
from sklearn.model_selection import GridSearchCV, GroupKFold
from threadpoolctl import threadpool_limits

from lerobot_kepler import bootstrap, metrics
# The evaluation's floor of held-out groups for a cluster bootstrap: with fewer, a resample that draws one
# episode again and again has a target that hardly varies, and the percentile interval runs to -1e3.
from lerobot_kepler.evaluation.scoring import MIN_CLUSTERS

RESULTS_KEY = "scene_probe"  # results.json's key: {task: probe_stage.run_stage's result}
FEATURES = ("z_v", "tokens", "pixels", "act_images")  # the report's order
BASELINE = "pixels"  # every other feature's paired difference is against it
# The ridge penalties the cross-validation chooses among, by decades around the paper's 10 (metrics.RIDGE_ALPHA):
# below 0.1 the solve on standardised features wider than the rows is ill-conditioned, above 1e6 every
# prediction is the train mean. Largest first: GridSearchCV keeps the first of tied penalties, and on a tie
# (folds whose targets do not vary score 0 at every penalty) the strongest is the safest.
ALPHAS = tuple(float(a) for a in np.logspace(6, -1, 8))
CV_FOLDS = 5  # GroupKFold folds over the train episodes (fewer when there are fewer episodes)


def fit_ridge(x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> tuple[object, float, int]:
    """The project's ridge probe (metrics.ridge_probe) fit on these rows [N, D] -> [N, T], its penalty chosen
    among ALPHAS by GroupKFold cross-validation over `groups` [N] (mean R^2 over folds). Returns (fitted
    probe, alpha, folds); with one group there is nothing to cross-validate: metrics.RIDGE_ALPHA, folds 0."""
    n_groups = len(np.unique(groups))
    if n_groups < 2:
        return metrics.ridge_probe().fit(x, y), metrics.RIDGE_ALPHA, 0
    folds = min(CV_FOLDS, n_groups)
    search = GridSearchCV(metrics.ridge_probe(), {"ridge__alpha": list(ALPHAS)}, cv=GroupKFold(folds), scoring="r2")
    # Many small solves: one BLAS thread, as the study runs its CLIs (stages.run_cli); on a shared 2-core
    # machine threaded BLAS made each solve ten times slower.
    with threadpool_limits(1):
        search.fit(x, y, groups=groups)
    return search.best_estimator_, float(search.best_params_["ridge__alpha"]), folds


def probe(features: dict[str, np.ndarray], targets: dict[str, np.ndarray], held_out: np.ndarray, groups: np.ndarray,
          stream: str) -> dict:
    """Held-out R^2 of every target [N, T] from every feature [N, D]: fit on the rows not `held_out`, scored
    on the held-out ones, cluster bootstrap over their `groups` (episodes) in resampling stream `stream`.
    Returns {"scores": [per (target, feature)], "differences": [per (target, feature other than pixels):
    feature - pixels, paired], "n_train_episodes", "n_held_out_episodes", "n_held_out"}."""
    held_out = np.asarray(held_out, dtype=bool)
    train = ~held_out
    groups = np.asarray(groups).astype(str)
    if not train.any() or not held_out.any():
        raise ValueError(f"{stream}: the probe needs train and held-out episodes, got {int(train.sum())} and "
                         f"{int(held_out.sum())} rows")
    clusters = groups[held_out]
    resample = len(np.unique(clusters)) >= MIN_CLUSTERS
    scores, differences = [], []
    for target, y in targets.items():
        y = np.asarray(y, dtype=np.float64)
        y_held = y[held_out]
        preds, reps = {}, {}
        for name in [f for f in FEATURES if f in features] + sorted(set(features) - set(FEATURES)):
            x = np.asarray(features[name], dtype=np.float64).reshape(len(y), -1)
            model, alpha, folds = fit_ridge(x[train], y[train], groups[train])
            preds[name] = model.predict(x[held_out]).reshape(y_held.shape)
            reps[name] = (bootstrap.r2_replicates(y_held, preds[name], clusters, stream=stream) if resample
                          else np.full(bootstrap.N_BOOT, np.nan))
            r2 = metrics.r2_score(y_held, preds[name])
            scores.append({"feature": name, "target": target, "r2": r2, **bootstrap.summarise(r2, reps[name]),
                           "alpha": alpha, "cv_folds": folds, "dim": int(x.shape[1])})
        if BASELINE in preds:
            base = metrics.r2_score(y_held, preds[BASELINE])
            for name in preds:
                if name != BASELINE:
                    test = bootstrap.paired_test(metrics.r2_score(y_held, preds[name]) - base, reps[name] - reps[BASELINE])
                    differences.append({"a": name, "b": BASELINE, "target": target, "difference": test["diff"],
                                        **{k: test[k] for k in ("se", "ci_low", "ci_high", "p")}})
    return {"scores": scores, "differences": differences, "n_train_episodes": int(len(np.unique(groups[train]))),
            "n_held_out_episodes": int(len(np.unique(clusters))), "n_held_out": int(held_out.sum()),
            "interval": "cluster bootstrap over held-out episodes" if resample else f"none (fewer than {MIN_CLUSTERS} held-out episodes)"}
