"""The paper's statistics on simulated data with a known answer: intervals cover a known difference
at about the nominal rate, and p-values are uniform under the null (cheap simulations)."""

import numpy as np
import pytest
from scipy import stats

from lerobot_kepler import metrics
from lerobot_kepler import bootstrap
from lerobot_kepler.evaluation.experiments import MAIN_PAIR_FACTORS, Runner
from lerobot_kepler.evaluation.report import label, objective_table_markdown
from lerobot_kepler.evaluation.scoring import mean_over_robots, paired_mean_over_robots

from .. import tolerances as tol

ROBOTS = ("flexiv", "ur5", "kuka")


def _robot_mean_test(rng, noise_a, noise_b, n_groups=12, per_group=20, n_boot=200):
    """One simulated study: per robot, grouped targets (group random effect, total variance 1) and two
    predictors y + N(0, noise^2); returns the robot-mean paired test record."""
    records, reps = [], {}
    for robot in ROBOTS:
        groups = np.repeat(np.arange(n_groups), per_group)
        y = (np.sqrt(0.5) * rng.normal(size=n_groups)[groups] + np.sqrt(0.5) * rng.normal(size=len(groups)))[:, None]
        pa, pb = y + noise_a * rng.normal(size=y.shape), y + noise_b * rng.normal(size=y.shape)
        diff = metrics.r2_score(y, pa) - metrics.r2_score(y, pb)
        reps[("a - b", "motor", robot)] = (bootstrap.r2_replicates(y, pa, groups, n_boot, stream=robot)
                                           - bootstrap.r2_replicates(y, pb, groups, n_boot, stream=robot))
        records.append({"feature": "a - b", "target": "motor", "robot": robot, "metric": "r2_diff", "value": diff})
    (rec,) = paired_mean_over_robots(records, reps, list(ROBOTS))
    return rec


def test_robot_mean_paired_bootstrap_covers_a_known_difference():
    """R^2 = 1 - noise^2 / var(y) with var(y) = 1, so the true mean difference is noise_b^2 - noise_a^2."""
    rng = np.random.default_rng(0)
    truth = 0.6**2 - 0.5**2
    recs = [_robot_mean_test(rng, 0.5, 0.6) for _ in range(100)]
    coverage = np.mean([r["ci_low"] <= truth <= r["ci_high"] for r in recs])
    assert 0.85 <= coverage <= 0.995, coverage  # nominal 0.95, a percentile bootstrap over 12 groups
    assert recs[0]["test"] == "paired cluster bootstrap" and recs[0]["robot"] == "all"
    assert np.mean([r["p"] < 0.05 for r in recs]) > 0.5  # and it has power against a real difference


def test_robots_with_equal_group_counts_resample_independently_and_features_of_one_robot_share_resamples():
    groups = np.repeat(np.arange(8), 5)  # flexiv and kuka both hold 8 groups out in the demo
    flexiv, _ = bootstrap.replicate_counts(groups, 2000, 0, stream="flexiv")
    kuka, _ = bootstrap.replicate_counts(groups, 2000, 0, stream="kuka")
    assert not np.array_equal(flexiv, kuka)
    # independent draws: the per-replicate counts of one group are uncorrelated across robots
    r = [stats.pearsonr(flexiv[:, g], kuka[:, g]).statistic for g in range(8)]
    assert np.max(np.abs(r)) < 0.1, r
    again, _ = bootstrap.replicate_counts(groups, 2000, 0, stream="flexiv")  # same robot: the same resamples (pairing)
    assert np.array_equal(flexiv, again)
    assert not np.array_equal(flexiv, bootstrap.replicate_counts(groups, 2000, 1, stream="flexiv")[0])


def test_robot_mean_interval_of_two_independent_robots_with_equal_group_counts_covers_the_truth():
    """Two robots, 12 groups each, y of variance 1 (a tenth of it between groups), prediction y + N(0, 0.5^2):
    R^2 = 1 - 0.25 on each robot, so the robot mean's truth is 0.75. mean_over_robots' stratified bootstrap
    covers it at about the nominal rate, and its SE is that of independent strata, sqrt(se_a^2 + se_b^2) / 2
    (shared resamples would add a covariance term of either sign to every study).
    (With half of y's variance between groups, sample R^2 is biased low at 12 groups: E = 0.724 and the
    interval covers 0.75 in 81% of studies; measured, see the issue-19 report.)"""
    rng = np.random.default_rng(3)
    robots, truth, covered = ["flexiv", "kuka"], 0.75, []
    for _ in range(100):
        records, reps = [], {}
        for robot in robots:
            groups = np.repeat(np.arange(12), 20)
            y = (np.sqrt(0.1) * rng.normal(size=12)[groups] + np.sqrt(0.9) * rng.normal(size=len(groups)))[:, None]
            pred = y + 0.5 * rng.normal(size=y.shape)
            records.append({"feature": "a", "target": "motor", "robot": robot, "metric": "r2", "value": metrics.r2_score(y, pred),
                            "probe": "ridge"})
            reps[("a", "motor", "ridge", None, robot)] = bootstrap.r2_replicates(y, pred, groups, 400, stream=robot)
        (mean,) = mean_over_robots(records, robots, reps)
        covered.append(mean["ci_low"] <= truth <= mean["ci_high"])
        strata = np.sqrt(sum(np.var(r, ddof=1) for r in reps.values())) / 2
        # se^2 / strata^2 = 1 + 2 cov / (var_a + var_b): 1 + r (at most) for the sample correlation r of the two
        # streams' replicates, which for independent streams has sd 1 / sqrt(n_boot - 1)
        r = tol.sampling(1.0, len(reps[("a", "motor", "ridge", None, "flexiv")]) - 1)
        below = 1 - np.sqrt(1 - r)  # the larger of the two relative deviations, sqrt(1 +- r) - 1
        assert mean["se"] == pytest.approx(strata, rel=below)
    assert 0.88 <= np.mean(covered) <= 0.99, np.mean(covered)


def test_robot_mean_paired_bootstrap_p_is_uniform_under_the_null():
    rng = np.random.default_rng(1)
    p = np.array([_robot_mean_test(rng, 0.5, 0.5)["p"] for _ in range(100)])
    assert 0.0 <= np.mean(p < 0.05) <= 0.12
    assert stats.kstest(p, "uniform").pvalue > 0.001


def test_spearman_p_of_d_corr_is_uniform_for_disjoint_pairs_and_anti_conservative_for_sampled_ones():
    """Why d_corr's interval is the cluster bootstrap: the Spearman p assumes independent pairs."""
    rng = np.random.default_rng(2)
    disjoint, sampled = [], []
    for s in range(100):
        z, y = rng.normal(size=(200, 4)), rng.normal(size=(200, 3))  # independent: rho = 0
        pairs = rng.permutation(200).reshape(100, 2)
        disjoint.append(metrics.distance_correlation(z, y, pairs=pairs, with_p=True)[1])
        sampled.append(metrics.distance_correlation(z, y, n_pairs=2000, seed=s, with_p=True)[1])
    assert stats.kstest(disjoint, "uniform").pvalue > 0.001
    assert np.mean(np.array(disjoint) < 0.05) <= 0.1
    assert np.mean(np.array(sampled) < 0.05) > 0.1  # shared rows: far more rejections than nominal


def _force(feature, values):
    rec = {"feature": feature, "target": "force", "robot": "ur5", "metric": "r2", "value": float(np.mean(values))}
    if len(values) > 1:
        rec["seed_values"] = list(values)
    return rec


def test_seed_tests_are_paired_t_or_one_sample_against_a_deterministic_baseline_only():
    a = [0.10, 0.12, 0.09, 0.11, 0.13]
    paired = Runner._seed_test([_force("kepler.z_v", a), _force("vo.z_v", [0.05, 0.08, 0.04, 0.06, 0.07])], "ur5", "kepler.z_v", "vo.z_v")
    assert paired["test"] == "paired t over seeds"
    assert paired["p"] == pytest.approx(stats.ttest_rel(a, [0.05, 0.08, 0.04, 0.06, 0.07]).pvalue)
    one = Runner._seed_test([_force("kepler.z_v", a), _force("ptvit", [0.01])], "ur5", "kepler.z_v", "ptvit")
    assert one["test"].startswith("one-sample") and "deterministic" in one["test"]
    assert one["p"] == pytest.approx(stats.ttest_1samp(a, 0.01).pvalue)
    # a trained encoder with one seed is not deterministic: no test rather than a wrong one
    assert Runner._seed_test([_force("kepler.z_v", a), _force("vo.z_v", [0.05])], "ur5", "kepler.z_v", "vo.z_v") is None


def test_paired_t_over_seeds_is_uniform_under_the_null():
    rng = np.random.default_rng(3)
    p = []
    for _ in range(300):
        shared = rng.normal(size=5)  # a seed effect both encoders share
        recs = [_force("kepler.z_v", shared + 0.1 * rng.normal(size=5)), _force("vo.z_v", shared + 0.1 * rng.normal(size=5))]
        p.append(Runner._seed_test(recs, "ur5", "kepler.z_v", "vo.z_v")["p"])
    assert stats.kstest(p, "uniform").pvalue > 0.001


def test_a_paired_difference_over_seeds_has_the_interval_of_its_seed_mean():
    """Seeds of very different quality: the record's value is the seed-averaged difference, and its CI and
    p are that average's (the seeds share the resamples), not seed 0's."""
    from lerobot_kepler.evaluation.scoring import RobotRows, paired_r2_records

    rng = np.random.default_rng(5)
    groups = np.repeat(np.arange(30), 10)
    y = rng.normal(size=(300, 3))
    seeds = [np.c_[y + noise * rng.normal(size=y.shape), rng.normal(size=(300, 4))] for noise in (0.2, 3.0)]
    baseline = [np.c_[y + 1.0 * rng.normal(size=y.shape), rng.normal(size=(300, 4))]]
    rows = RobotRows("ur5", 6, {"a": seeds, "b": baseline}, {"motor": y}, groups % 3 == 0, groups.astype(str), groups,
                     np.tile(np.arange(10), 30), None)
    rec, reps = paired_r2_records(rows, "a", "b", "motor", n_boot=300)
    assert rec["value"] == pytest.approx(np.mean(rec["seed_values"]))
    assert rec["seed_values"][0] > 0 > rec["seed_values"][1]  # one seed better than b, one worse
    assert rec["ci_low"] <= rec["value"] <= rec["ci_high"] and rec["ci_high"] < rec["seed_values"][0]
    # the replicates centre on the seed mean: within a few of their sd (a bootstrap's bias is of smaller order)
    assert reps.mean() == pytest.approx(rec["value"], abs=tol.sampling(reps.std(ddof=1), 1))


def test_objective_experiment_ranks_encoders_and_tests_the_robot_mean_difference():
    """`--experiments objective`: z_v of each role scored per robot and on the mean, with the paired
    robot-mean bootstrap of the matched pairs (OBJECTIVE_PAIRS); an encoder with less noise wins with CI above 0."""
    from lerobot_kepler.evaluation.scoring import RobotRows

    rng = np.random.default_rng(4)
    robots = {}
    groups = np.repeat(np.arange(30), 10)
    for robot in ROBOTS:
        y, ee = rng.normal(size=(300, 4)), rng.normal(size=(300, 15))
        feats = {f"{role}.z_v": [np.c_[y + noise * rng.normal(size=y.shape), rng.normal(size=(300, 8))]]
                 for role, noise in (("kepler", 1.0), ("export", 0.5), ("vo", 2.0), ("vov", 1.5), ("export_shuffled", 3.0))}
        feats["ptvit"] = [np.c_[y + 2.5 * rng.normal(size=y.shape), rng.normal(size=(300, 8))]]  # a frozen baseline, one "seed"
        robots[robot] = RobotRows(robot, 7, feats, {"motor": y, "ee": ee, "force": ee[:, :6]}, groups % 3 == 0,
                                  groups.astype(str), groups, np.tile(np.arange(10), 30), None)
    records = Runner(robots, n_boot=100).run(["objective"])
    mean = {(r["feature"], r["metric"]): r for r in records if r["robot"] == "all" and r["target"] == "motor"}
    r2 = {f: mean[(f"{f}.z_v", "r2")]["value"] for f in ("kepler", "export", "vo", "vov")}
    assert r2["export"] > r2["kepler"] > r2["vov"] > r2["vo"]
    better = mean[("export.z_v - kepler.z_v", "r2_diff")]
    assert better["ci_low"] > 0 and better["p"] < 0.05 and better["factor"] == "objective"
    assert mean[("kepler.z_v - vo.z_v", "r2_diff")]["factor"] == "state in training"
    # arms that differ in more than one factor are never paired: export_terms vs the paper-objective control
    assert ("export.z_v - vo.z_v", "r2_diff") not in mean and ("kepler.z_v - vov.z_v", "r2_diff") not in mean
    assert {"rankme", "dcorr"} <= {m for _, m in mean} | {r["metric"] for r in records if r["robot"] == "ur5"}
    # the fused roles against the frozen baseline, on the main targets and force; the controls are not paired with it
    frozen = mean[("export.z_v - ptvit", "r2_diff")]
    assert frozen["ci_low"] > 0 and frozen["factor"] == MAIN_PAIR_FACTORS["ptvit"] and ("vo.z_v - ptvit", "r2_diff") not in mean
    force = {r["feature"] for r in records if r["robot"] == "all" and r["target"] == "force" and r["metric"] == "r2_diff"}
    assert {"kepler.z_v - vo.z_v", "kepler.z_v - ptvit", "export.z_v - ptvit"} <= force
    assert mean[("ptvit", "r2")]["value"] < r2["vo"]
    own = mean[("export.z_v - export_shuffled.z_v", "r2_diff")]  # each role against its own weight-shuffled copy
    assert own["ci_low"] > 0 and ("kepler.z_v - export_shuffled.z_v", "r2_diff") not in mean
    table = objective_table_markdown(records, {"export.z_v": "export_terms"})
    assert "| export_terms − Kepler z_v | objective | motor |" in table
    assert "| export_terms (weight-shuffled) | " + f"{mean[('export_shuffled.z_v', 'r2')]['value']:.3f}" in table
    # one robot's table: that robot's cells and paired rows, none of the mean's
    ur5 = {(r["feature"], r["target"], r["metric"]): r for r in records if r["robot"] == "ur5"}
    table = objective_table_markdown(records, {"export.z_v": "export_terms"}, robot="ur5")
    assert "Paired cluster bootstrap on ur5 " in table and "robot mean" not in table
    assert "| export_terms | " + f"{ur5[('export.z_v', 'motor', 'r2')]['value']:.3f}" in table
    assert f"| {label('export.z_v - ptvit', {'export.z_v': 'export_terms'})} | {MAIN_PAIR_FACTORS['ptvit']} | force | {ur5[('export.z_v - ptvit', 'force', 'r2_diff')]['value']:.3f} |" in table
