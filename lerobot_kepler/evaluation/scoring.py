"""Score features on one robot's rows: probes fit on train rows, scores on held-out rows, as records.

A record is one number: {"feature", "target", "robot", "metric", "value", ...}. Features hold one
[N, D] array per training seed; "value" is the mean over seeds and "std" their spread. For a
single-seed feature "se"/"ci_low"/"ci_high" are the cluster bootstrap over held-out groups
(`bootstrap.py`); with several seeds they are the bootstrap of seed 0 (the table's +- is "std").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_kepler import metrics
from lerobot_kepler import bootstrap
from lerobot_kepler.data.datasets import ProbeDataset
from lerobot_kepler.metrics import ridge_probe

from .probes import MLPProbe, early_stopped_mlp_probe, logistic_probe
from .targets import add_force_perp_pose, gripper_labels, is_converted, regression_targets

PROBES = ("ridge", "mlp", "mlp_es")  # linear; MLP to convergence; early-stopped MLP (probes.py)

SCORE_ON = ("test", "val")  # the held-out side probes are scored on: test for a reported table, val to choose
MIN_CLUSTERS = 5  # fewer held-out groups than this: bootstrap over episodes instead (noted in the record)


@dataclass
class RobotRows:
    """All rows of one robot type (datasets of one robot concatenated, e.g. cfg1 + cfg2 = flexiv)."""

    robot: str
    dof: int | None
    features: dict[str, list[np.ndarray]]
    targets: dict[str, np.ndarray]
    held_out: np.ndarray
    group: np.ndarray
    scene: np.ndarray
    frame_index: np.ndarray
    gripper: np.ndarray | None
    notes: list[str] = field(default_factory=list)

    @property
    def train(self) -> np.ndarray:
        return ~self.held_out

    @property
    def clusters(self) -> tuple[np.ndarray, str]:
        """Held-out rows' bootstrap clusters: split groups, or episodes when groups are too few
        ("none" when even episodes are fewer than two: no interval is computed)."""
        groups = self.group[self.held_out]
        if len(np.unique(groups)) >= MIN_CLUSTERS:
            return groups, "group"
        episodes = self.scene[self.held_out]
        return episodes, "episode" if len(np.unique(episodes)) >= 2 else "none"


def _r2_reps(y_held, pred, clusters, kind, n_boot, robot: str) -> np.ndarray:
    """Bootstrap replicates of R^2, all NaN when there are too few clusters to resample. The robot is
    the resampling stream: every feature of one robot shares its resamples (the paired tests), and
    robots resample independently (the robot mean's stratified bootstrap)."""
    if kind == "none":
        return np.full(n_boot, np.nan)
    return bootstrap.r2_replicates(y_held, pred, clusters, n_boot, stream=robot)


def assemble(robot: str, parts: list[tuple[ProbeDataset, dict[str, list[np.ndarray]]]], target_specs=None,
             score_on: str = "test") -> RobotRows:
    """Concatenate datasets of one robot type with their extracted features (name -> seed arrays).

    Probes fit on the train rows and are scored on the `score_on` side of the three-way split ("test", or
    "val" while choosing); the other held-out side is dropped here, so a choice never reads the test rows
    and a reported table never mixes validation rows into its test ones."""
    if score_on not in SCORE_ON:
        raise ValueError(f"score_on {score_on!r}: use one of {SCORE_ON}")
    keeps = [~d.held_out | (d.validation if score_on == "val" else d.test) for d, _ in parts]
    names = sorted(set.intersection(*(set(f) for _, f in parts)))
    target_sets = [{t: v[k] for t, v in regression_targets(d, target_specs).items()} for (d, _), k in zip(parts, keeps)]
    target_names = sorted(set.intersection(*(set(t) for t in target_sets)))
    data0 = parts[0][0]
    converted = all(is_converted(d) for d, _ in parts)

    def cat(arrays):
        return np.concatenate([a[k] for a, k in zip(arrays, keeps)])

    held_out = cat([d.held_out for d, _ in parts])
    targets = add_force_perp_pose({t: np.concatenate([ts[t] for ts in target_sets]) for t in target_names}, ~held_out)
    return RobotRows(
        robot=robot,
        dof=data0.robot.dof if data0.robot is not None else None,
        features={n: [cat([f[n][s] for _, f in parts]) for s in range(len(parts[0][1][n]))] for n in names},
        targets=targets,
        held_out=held_out,
        group=cat([np.char.add(f"{d.name}:", d.group.astype(str)) for d, _ in parts]),
        scene=cat([d.scene for d, _ in parts]),
        frame_index=cat([d.frame_index for d, _ in parts]),
        gripper=cat([gripper_labels(d) for d, _ in parts]) if converted and not target_specs else None,
    )


def make_record(feature, target, robot, metric, values, **extra) -> dict:
    """One record from per-seed `values` [S]: "value" their mean, "std"/"seed_values" with several seeds."""
    values = np.asarray(values, dtype=np.float64)
    rec = {"feature": feature, "target": target, "robot": robot, "metric": metric,
           "value": float(np.mean(values)), "n_seeds": int(len(values))}
    if len(values) > 1:
        rec["std"] = float(np.std(values, ddof=1))
        rec["seed_values"] = [float(v) for v in values]
    rec.update(extra)
    return rec


def fit_predict(rows: RobotRows, x_fit: np.ndarray, y: np.ndarray, x_eval: np.ndarray, probe: str, seed: int = 0,
                mlp_epochs: int | None = None) -> np.ndarray:
    """Fit a probe (one of PROBES) on train rows of x_fit, predict the held-out rows of x_eval."""
    if probe == "ridge":
        model = ridge_probe()
    elif probe == "mlp":
        model = MLPProbe(seed=seed, **({"epochs": mlp_epochs} if mlp_epochs else {}))
    elif probe == "mlp_es":
        model = early_stopped_mlp_probe(seed=seed)
    else:
        raise ValueError(f"unknown probe {probe!r}; choose from {PROBES}")
    pred = model.fit(x_fit[rows.train], y[rows.train]).predict(x_eval[rows.held_out])
    return pred.reshape(len(pred), *y.shape[1:])  # sklearn drops a single target column's axis


def r2_records(rows: RobotRows, feature: str, target: str, probe: str = "ridge", fit_on: str | None = None,
               n_boot: int = bootstrap.N_BOOT, mlp_epochs: int | None = None, keep_predictions: bool = False):
    """R^2 of `target` from `feature` (probe fit on `fit_on`'s train rows when given: probe transfer).
    Returns (record, bootstrap replicates of the seed-mean R^2 [B], held-out predictions per seed)."""
    y = rows.targets[target]
    fit_arrays = rows.features[fit_on or feature]
    preds = [fit_predict(rows, xf, y, xe, probe, seed=s, mlp_epochs=mlp_epochs)
             for s, (xf, xe) in enumerate(zip(fit_arrays, rows.features[feature]))]
    y_held = y[rows.held_out]
    scores = [metrics.r2_score(y_held, p) for p in preds]
    clusters, cluster_kind = rows.clusters
    # The seeds share the robot's resamples (bootstrap.replicate_counts), so the seed-mean's replicates average.
    reps = np.mean([_r2_reps(y_held, p, clusters, cluster_kind, n_boot, rows.robot) for p in preds], axis=0)
    extra = {"probe": probe, "n": int(rows.held_out.sum()), "cluster": cluster_kind, **bootstrap.summarise(float(np.mean(scores)), reps)}
    if fit_on:
        extra["fit_on"] = fit_on
    rec = make_record(feature, target, rows.robot, "r2", scores, **extra)
    return rec, reps, preds if keep_predictions else None


def paired_r2_records(rows: RobotRows, feature_a: str, feature_b: str, target: str, n_boot: int = bootstrap.N_BOOT) -> tuple[dict, np.ndarray]:
    """Paired cluster bootstrap of R^2(a) - R^2(b) on the same held-out resamples, seed s of a against
    seed s of b (b's seed 0 when b has one: a deterministic baseline). value = the difference averaged
    over seeds; se / CI / p are those of that seed-averaged difference: every seed sees the same
    resamples (bootstrap.replicate_counts depends on the groups and the robot only), so its replicates average too.
    Returns (record, the seed-averaged difference replicates [B]) (the robot mean's test averages them)."""
    y = rows.targets[target]
    y_held = y[rows.held_out]
    clusters, cluster_kind = rows.clusters
    pred_b = [fit_predict(rows, x, y, x, "ridge") for x in rows.features[feature_b]]
    diffs, reps = [], []
    for s, xa in enumerate(rows.features[feature_a]):
        pa, pb = fit_predict(rows, xa, y, xa, "ridge"), pred_b[min(s, len(pred_b) - 1)]
        diffs.append(metrics.r2_score(y_held, pa) - metrics.r2_score(y_held, pb))
        reps.append(_r2_reps(y_held, pa, clusters, cluster_kind, n_boot, rows.robot)
                    - _r2_reps(y_held, pb, clusters, cluster_kind, n_boot, rows.robot))
    mean_reps = np.mean(reps, axis=0)
    test = bootstrap.paired_test(float(np.mean(diffs)), mean_reps)
    rec = make_record(f"{feature_a} - {feature_b}", target, rows.robot, "r2_diff", diffs, cluster=cluster_kind,
                  n=int(rows.held_out.sum()), **{k: test[k] for k in ("se", "ci_low", "ci_high", "p")})
    return rec, mean_reps


def paired_mean_over_robots(records: list[dict], diff_replicates: dict, robots: list[str]) -> list[dict]:
    """The paper's headline test: R^2(a) - R^2(b) averaged over `robots`, with the paired cluster
    bootstrap of that mean (each robot's held-out groups resampled independently, the same resamples
    for a and b: a stratified paired bootstrap) -> records with robot "all", CI and two-sided p.
    `diff_replicates` {(feature "a - b", target, robot): [B]}."""
    keyed: dict[tuple, dict[str, dict]] = {}
    for r in records:
        if r["metric"] == "r2_diff" and r["robot"] in robots:
            keyed.setdefault((r["feature"], r["target"]), {})[r["robot"]] = r
    out = []
    for (feature, target), per_robot in keyed.items():
        reps = [diff_replicates.get((feature, target, robot)) for robot in robots]
        if set(per_robot) != set(robots) or any(x is None for x in reps):
            continue
        seeds = [per_robot[r].get("seed_values", [per_robot[r]["value"]]) for r in robots]
        if len({len(x) for x in seeds}) != 1:
            continue
        per_seed = np.mean(np.array(seeds), axis=0)  # the robot mean per seed; reps are seed-averaged already
        test = bootstrap.paired_test(float(per_seed.mean()), np.mean(reps, axis=0))
        rec = make_record(feature, target, "all", "r2_diff", per_seed, robots=list(robots), test="paired cluster bootstrap")
        rec.update({k: test[k] for k in ("se", "ci_low", "ci_high", "p")})
        out.append(rec)
    return out


def rankme_record(rows: RobotRows, feature: str) -> dict:
    arrays = rows.features[feature]
    return make_record(feature, "none", rows.robot, "rankme", [metrics.rankme(a[rows.held_out]) for a in arrays],
                   dim=int(arrays[0].shape[1]), n=int(rows.held_out.sum()))


def gripper_records(rows: RobotRows, feature: str) -> list[dict]:
    """Gripper closed/open classification on held-out rows: accuracy and AUROC."""
    labels = rows.gripper
    if labels is None or len(np.unique(labels[rows.train])) < 2 or len(np.unique(labels[rows.held_out])) < 2:
        return []
    acc, auc = [], []
    for x in rows.features[feature]:
        probe = logistic_probe().fit(x[rows.train], labels[rows.train])
        score = probe.decision_function(x[rows.held_out])
        acc.append(float(((score > 0) == labels[rows.held_out]).mean()))
        auc.append(metrics.auroc(labels[rows.held_out], score))
    n = int(rows.held_out.sum())
    return [make_record(feature, "gripper", rows.robot, "accuracy", acc, n=n),
            make_record(feature, "gripper", rows.robot, "auroc", auc, n=n)]


DCORR_BOOT = 200  # d_corr replicates re-rank n_pairs distances each, so fewer than the R^2 bootstrap


def geometry_records(rows: RobotRows, feature: str, targets=("motor", "ee"), n_pairs: int = 20_000,
                     lda_window: int = 4, n_boot: int = DCORR_BOOT) -> list[dict]:
    """d_corr per target (with a cluster-bootstrap interval of seed 0, and the Spearman p-value, the
    largest over seeds, which ignores that sampled pairs are dependent), R_LDA (views = `lda_window` consecutive
    frames of one scene), alignment (consecutive frames) and uniformity, all on held-out rows."""
    held = rows.held_out
    classes = metrics.temporal_classes(rows.scene[held], rows.frame_index[held], lda_window)
    pairs = metrics.temporal_neighbour_pairs(rows.scene[held], rows.frame_index[held])
    clusters, cluster_kind = rows.clusters
    out, n = [], int(held.sum())
    for target in targets:
        if target in rows.targets:
            y = rows.targets[target][held]
            tests = [metrics.distance_correlation(x[held], y, n_pairs, with_p=True) for x in rows.features[feature]]
            values = [rho for rho, _ in tests]
            # The Spearman p treats the sampled pairs as independent, which they are not (pairs share
            # frames, frames share scenes): it is reported as the paper does, the CI is the bootstrap's.
            extra = {"n": n, "n_pairs": n_pairs, "cluster": cluster_kind, "spearman_p": max(p for _, p in tests)}
            if cluster_kind != "none" and n_boot:
                z0 = rows.features[feature][0][held]
                reps = bootstrap.statistic_replicates(
                    clusters, lambda idx: metrics.distance_correlation(z0[idx], y[idx], n_pairs), n_boot, stream=rows.robot)  # noqa: B023 (called within this iteration)
                extra.update(bootstrap.summarise(values[0], reps))
            out.append(make_record(feature, target, rows.robot, "dcorr", values, **extra))
    arrays = [x[held] for x in rows.features[feature]]
    out.append(make_record(feature, "none", rows.robot, "r_lda", [metrics.lda_effective_rank(x, classes) for x in arrays],
                       n=n, window=lda_window, dim=int(arrays[0].shape[1])))
    if len(pairs):
        out.append(make_record(feature, "none", rows.robot, "alignment",
                           [metrics.alignment(x[pairs[:, 0]], x[pairs[:, 1]]) for x in arrays], n=n))
    out.append(make_record(feature, "none", rows.robot, "uniformity", [metrics.uniformity(x) for x in arrays], n=n))
    return out


def mean_over_robots(records: list[dict], robots: list[str], replicates: dict | None = None, **extra) -> list[dict]:
    """Per (feature, target, metric, probe, fit_on): the mean over `robots` (per seed, then mean
    +- std over seeds) as a record with robot "all"; only keys scored on every one of `robots`.
    `replicates` {(feature, target, probe, fit_on, robot): [B]} gives the mean's bootstrap SE/CI
    (robots resampled independently, so the replicate means are a stratified bootstrap)."""
    keyed: dict[tuple, dict[str, dict]] = {}
    for r in records:
        if r["robot"] in robots:
            key = (r["feature"], r["target"], r["metric"], r.get("probe"), r.get("fit_on"))
            keyed.setdefault(key, {})[r["robot"]] = r
    out = []
    for (feature, target, metric, probe, fit_on), per_robot in keyed.items():
        if set(per_robot) != set(robots):
            continue
        seeds = [per_robot[r].get("seed_values", [per_robot[r]["value"]]) for r in robots]
        if len({len(s) for s in seeds}) != 1:
            continue
        per_seed = np.mean(np.array(seeds), axis=0)
        rec = make_record(feature, target, "all", metric, per_seed, robots=list(robots), **extra)
        reps = [(replicates or {}).get((feature, target, probe, fit_on, r)) for r in robots]
        if metric == "r2" and all(x is not None and np.isfinite(x).any() for x in reps):
            rec.update(bootstrap.summarise(float(per_seed[0]), np.mean(reps, axis=0)))
        if probe:
            rec["probe"] = probe
        if fit_on:
            rec["fit_on"] = fit_on
        out.append(rec)
    return out
