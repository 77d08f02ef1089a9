"""The paper's experiments as record producers, one function per table family.

Feature naming convention (the `NAME=` prefix of `--features`):

| name | role | used by |
|------|------|---------|
| `kepler` | the Kepler encoder under test (z_v, z, z_state) | main, geometry, storage, probe_transfer, force |
| `vo` | the vision-only control encoder (z_v^vo) | main, geometry, force |
| `ptvit`, `pca<d>`, `linhead`, callables | frozen baselines | main, geometry, force (ptvit) |
| `spec_<robot>` | per-robot specialist encoders | matrix (specialist transfer matrix) |
| `loro_<robot>` | encoder trained without `<robot>` | loro (probed on `<robot>` only) |
| `matched` | data-budget-matched encoder | matched |
| `nojsig` | the Kepler encoder's recipe with `joint_sigreg=False` (no SIGReg on z) | sigreg_ablation |

| experiment | paper table | records |
|------------|-------------|---------|
| `main` | main + per-embodiment break-out (phase1diag, phase1rankme, crossmodal) + gripper | ridge R^2 motor/ee per robot and mean ("all"), RankMe, gripper accuracy/AUROC, paired bootstrap of kepler.z_v against every baseline |
| `geometry` | geometry + secondary ablations | d_corr, R_LDA, alignment, uniformity |
| `storage` | storage | full-context z (and state-only latent) ridge + MLP |
| `probe_transfer` | transfer | ridge and MLP fit on z, scored on z_v |
| `force` | forceonly | force, pose, force-perp-pose; seed t-tests |
| `matrix` | phase1matrix, phase1rankme | every specialist on every robot, with its RankMe |
| `loro` | loro | each loro_<robot> on its held-out robot |
| `matched` | matched | matched encoder's motor R^2 |
| `mlp` | state read-out | MLP probes on motor for the main features: 2 x 512 trained to convergence (`mlp`) and early-stopped (`mlp_es`: sklearn MLPRegressor, at most 200 iterations), beside ridge |
| `sigreg_ablation` | secondary ablations (joint SIGReg) | z_v and z of `kepler` and `nojsig`: ridge R^2, RankMe, paired robot-mean difference kepler - nojsig |
| `triplet` | secondary ablations (triplet accuracy) | triplet accuracy per negative tier (triplets.TIERS) of the main features |
| `retrieval` | secondary ablations (state retrieval) | R@1, R@10 of held-out frames ranked by the ridge-predicted ee state (motor where there is no ee), with the pool size |
| `objective` | objective comparison | z_v of `kepler`, `export`, `subsets`, `vo`, `vo_export`, `vov` encoders and their `<role>_shuffled` copies: R^2 motor/ee/force, d_corr, RankMe, paired differences of the matched pairs of OBJECTIVE_PAIRS (arms differing in one named factor) and of each role against its shuffled copy |

"all" averages the robots that carry every main target (the paper's flexiv/ur5/kuka mean: robots
without a F/T sensor have no ee target and are reported per robot only).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from lerobot_kepler import bootstrap
from .extractors.pca import ROLE as PCA_ROLE
from .extractors.pca import role as pca_role
from .triplets import retrieval_recall, triplet_accuracy
from .scoring import (DCORR_BOOT, RobotRows, geometry_records, gripper_records, make_record, mean_over_robots, paired_mean_over_robots,
                      paired_r2_records, r2_records, rankme_record)

EXPERIMENTS = ("main", "geometry", "storage", "probe_transfer", "force", "matrix", "loro", "matched", "mlp", "objective",
               "sigreg_ablation", "triplet", "retrieval")
NO_JOINT_SIGREG = "nojsig"  # the role of the encoder trained without SIGReg(z)
PAPER_TARGETS = ("motor", "ee")
FORCE_TARGETS = ("force", "pose", "force_perp_pose")
ENCODER_ROLES = ("spec_", "loro_", "matched")
MAIN_ENCODER, CONTROL = "kepler.z_v", "vo.z_v"
# Features that are a deterministic function of the split (no training seed): a one-sample test
# against them is exact; against a trained encoder with one seed no seed test is possible.
DETERMINISTIC = ("ptvit", PCA_ROLE, "pixels")  # roles (extractors.pca.role): every pca<d> is "pca"
# `objective`: encoders trained with different objectives, compared on z_v (kepler-probe --experiments
# objective --features kepler:A export:B vo:C vov:D); each role's z_v is scored like the main feature.
OBJECTIVE_ROLES = ("kepler", "export", "subsets", "vo", "vo_export", "vov")
SHUFFLED = "_shuffled"  # `<role>_shuffled=shuffled:DIR`: that role's weight-shuffled control (extractors.shuffle_weights)
# `objective`'s paired differences: (a, b, the one factor the two runs differ in). kepler = paper objective,
# export = export_terms; vo / vo_export = the vision-only control under paper / export_terms; vov = the
# multi-view vision-only control (examples/objective_comparison.py trains each; evaluation.matching checks it).
OBJECTIVE_PAIRS = (("export", "kepler", "objective"), ("subsets", "kepler", "objective"),
                   ("kepler", "vo", "state in training"), ("export", "vo_export", "state in training"),
                   ("vov", "vo", "vision-only objective"))
SHUFFLED_FACTOR = "training (the same weights, permuted per tensor)"
# `objective`'s roles that see state in training, each paired against the frozen baselines given beside it
FUSED_ROLES, FROZEN_BASELINES = ("kepler", "export", "subsets"), ("ptvit", PCA_ROLE)
# The main experiment's pairs "kepler.z_v - b": what b's row varies, by b's role (the report's "differs only in").
MAIN_PAIR_FACTORS = {
    "vo": "state in training (the vision-only control; same recipe only if trained so: evaluation.matching)",
    "kepler" + SHUFFLED: SHUFFLED_FACTOR,
    "ptvit": "the trained fuser over the same frozen backbone (mean-pooled tokens)",
    PCA_ROLE: "the trained fuser vs a PCA of the same backbone's pooled tokens",
    "linhead": "the trained fuser vs a linear head on the same backbone",
    "pixels": "floor: raw pixels, no backbone",
}


def main_features(names) -> list[str]:
    """Features of the main table: z_v of kepler / vo / other named encoders, and frozen baselines."""
    out = []
    for name in names:
        role = name.split(".")[0]
        if role.startswith(ENCODER_ROLES):
            continue
        if "." not in name or name.endswith(".z_v"):
            out.append(name)
    order = {MAIN_ENCODER: 0, CONTROL: 1, "linhead": 2, PCA_ROLE: 3, "ptvit": 4}
    return sorted(out, key=lambda n: (order.get(n, order.get(pca_role(n), 5)), n))


def main_targets(rows: RobotRows) -> list[str]:
    paper = [t for t in PAPER_TARGETS if t in rows.targets]
    if "motor" in rows.targets:
        return paper
    return sorted(rows.targets)  # generic datasets: state, force, user targets


def _aggregate_robots(all_rows: dict[str, RobotRows]) -> list[str]:
    wanted = set().union(*(main_targets(r) for r in all_rows.values()))
    return [name for name, rows in all_rows.items() if wanted <= set(rows.targets)]


class Runner:
    """Runs experiments over robots; collects records and bootstrap replicates for the means."""

    def __init__(self, robots: dict[str, RobotRows], n_boot: int = bootstrap.N_BOOT, mlp_epochs: int | None = None):
        self.robots, self.n_boot, self.mlp_epochs = robots, n_boot, mlp_epochs
        self.replicates: dict[tuple, np.ndarray] = {}
        self.diff_replicates: dict[tuple, np.ndarray] = {}
        self.mean_robots = _aggregate_robots(robots)

    def _r2(self, rows, feature, target, experiment, probe="ridge", fit_on=None, **extra):
        rec, reps, _ = r2_records(rows, feature, target, probe, fit_on, self.n_boot, self.mlp_epochs)
        self.replicates[(feature, target, probe, fit_on, rows.robot)] = reps
        return {**rec, "experiment": experiment, **extra}

    def _with_mean(self, records: list[dict], experiment: str, robots=None) -> list[dict]:
        robots = robots or self.mean_robots
        # r2_diff means come from `_paired_mean`, which adds the paired bootstrap of the mean
        return records + [{**r, "experiment": experiment} for r in mean_over_robots(records, robots, self.replicates)
                          if r["metric"] != "r2_diff"] if robots else records

    def main(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            feats = [f for f in main_features(rows.features)]
            for feature in feats:
                out += [self._r2(rows, feature, t, "main") for t in main_targets(rows)]
                out.append({**rankme_record(rows, feature), "experiment": "main"})
                out += [{**r, "experiment": "main"} for r in gripper_records(rows, feature)]
            if MAIN_ENCODER in rows.features:
                for other in (f for f in feats if f != MAIN_ENCODER):
                    out += [self._paired(rows, MAIN_ENCODER, other, t, "main") for t in main_targets(rows)]
        return self._with_mean(out, "main") + self._paired_mean(out, "main")

    def _paired(self, rows, feature_a, feature_b, target, experiment, factor: str | None = None) -> dict:
        rec, reps = paired_r2_records(rows, feature_a, feature_b, target, self.n_boot)
        self.diff_replicates[(rec["feature"], target, rows.robot)] = reps
        factor = factor or MAIN_PAIR_FACTORS.get(pca_role(feature_b))
        return {**rec, "experiment": experiment, **({"factor": factor} if factor else {})}

    def _paired_mean(self, records, experiment) -> list[dict]:
        """Paired cluster-bootstrap differences on the robot mean (the paper's headline test)."""
        if not self.mean_robots:
            return []
        factors = {r["feature"]: r["factor"] for r in records if "factor" in r}
        return [{**r, "experiment": experiment, **({"factor": factors[r["feature"]]} if r["feature"] in factors else {})}
                for r in paired_mean_over_robots(records, self.diff_replicates, self.mean_robots)]

    def geometry(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            for feature in main_features(rows.features):
                found = geometry_records(rows, feature, main_targets(rows), n_boot=min(self.n_boot, DCORR_BOOT))
                out += [{**r, "experiment": "geometry"} for r in found]
        return self._with_mean(out, "geometry")

    def storage(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            for feature in ("kepler.z", "kepler.z_state"):
                if feature in rows.features:
                    for t in main_targets(rows):
                        out.append(self._r2(rows, feature, t, "storage"))
                        if feature == "kepler.z":
                            out.append(self._r2(rows, feature, t, "storage", probe="mlp"))
        return self._with_mean(out, "storage")

    def probe_transfer(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            if {"kepler.z", MAIN_ENCODER} <= set(rows.features):
                for t in main_targets(rows):  # ridge (the paper's table) and the MLP read-out, fit on z, scored on z_v
                    out += [self._r2(rows, MAIN_ENCODER, t, "probe_transfer", probe=p, fit_on="kepler.z") for p in ("ridge", "mlp")]
        return self._with_mean(out, "probe_transfer")

    def force(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            feats = [f for f in (MAIN_ENCODER, CONTROL, "ptvit") if f in rows.features]
            for feature in feats:
                out += [self._r2(rows, feature, t, "force") for t in FORCE_TARGETS if t in rows.targets]
            for other in feats[1:]:
                test = self._seed_test(out, rows.robot, MAIN_ENCODER, other)
                if test:
                    out.append(test)
        return out

    @staticmethod
    def _seed_test(records, robot, feature_a, feature_b) -> dict | None:
        """Paired t-test over training seeds of force R^2 (the paper's "5-seed paired t"); a one-sample
        t-test against b's value only when b is deterministic (DETERMINISTIC: a frozen baseline); None
        when b is a trained encoder whose seed count differs from a's."""
        pick = {r["feature"]: r for r in records if r["robot"] == robot and r["target"] == "force" and r["metric"] == "r2"}
        if feature_a not in pick or feature_b not in pick:
            return None
        a = np.array(pick[feature_a].get("seed_values", [pick[feature_a]["value"]]))
        b = np.array(pick[feature_b].get("seed_values", [pick[feature_b]["value"]]))
        paired = len(b) == len(a)
        if len(a) < 2 or not (paired or (len(b) == 1 and pca_role(feature_b) in DETERMINISTIC)):
            return None
        test = stats.ttest_rel(a, b) if paired else stats.ttest_1samp(a, float(b[0]))
        return {"experiment": "force", "feature": f"{feature_a} - {feature_b}", "target": "force", "robot": robot,
                "metric": "r2_diff", "value": float(a.mean() - b.mean()), "p": float(test.pvalue),
                "test": "paired t over seeds" if paired else f"one-sample t over seeds ({feature_b} is deterministic)",
                "n_seeds": int(len(a))}

    def matrix(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            for feature in sorted(f for f in rows.features if f.startswith("spec_") and f.endswith(".z_v")):
                train_robot = feature[len("spec_"): -len(".z_v")]
                out += [self._r2(rows, feature, t, "matrix", train_robot=train_robot) for t in main_targets(rows)]
                out.append({**rankme_record(rows, feature), "experiment": "matrix", "train_robot": train_robot})  # specialist RankMe column
        return out

    def loro(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            feature = f"loro_{rows.robot}.z_v"
            if feature in rows.features:
                out += [self._r2(rows, feature, t, "loro", held_out_robot=rows.robot) for t in main_targets(rows)]
        return out

    def matched(self) -> list[dict]:
        return [self._r2(rows, "matched.z_v", "motor", "matched") for rows in self.robots.values()
                if "matched.z_v" in rows.features and "motor" in rows.targets]

    def mlp(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            target = "motor" if "motor" in rows.targets else main_targets(rows)[0]
            out += [self._r2(rows, f, target, "mlp", probe=p) for f in main_features(rows.features) for p in ("ridge", "mlp", "mlp_es")]
        return self._with_mean(out, "mlp")

    def objective(self) -> list[dict]:
        """z_v of each objective's encoder: ridge R^2 on every main target and force, d_corr, RankMe,
        the paired cluster bootstrap of each pair of OBJECTIVE_PAIRS whose two roles are present (arms
        that differ in the named factor only), and of each encoder against its weight-shuffled copy
        (`<role>_shuffled`) where one is given. Frozen baselines of the same backbone (`ptvit`, `pca<d>`)
        given beside them are scored too, and each fused role's z_v is paired against them (the paper's
        "z_v minus PT-ViT" row, under each objective). Force, where the rows have it, is scored and
        paired like the main targets: it is the target the state-in-training pairs are about."""
        out = []
        for rows in self.robots.values():
            feats = [f"{r}.z_v" for r in OBJECTIVE_ROLES if f"{r}.z_v" in rows.features]
            shuffled = {f: f"{f.split('.')[0]}{SHUFFLED}.z_v" for f in feats if f"{f.split('.')[0]}{SHUFFLED}.z_v" in rows.features}
            frozen = [f for f in main_features(rows.features) if pca_role(f) in FROZEN_BASELINES]
            targets = main_targets(rows) + [t for t in ("force",) if t in rows.targets]
            for feature in feats + list(shuffled.values()) + frozen:
                out += [self._r2(rows, feature, t, "objective") for t in targets]
                out.append({**rankme_record(rows, feature), "experiment": "objective"})
                out += [{**r, "experiment": "objective"} for r in geometry_records(rows, feature, main_targets(rows), n_boot=0)
                        if r["metric"] == "dcorr"]
            pairs = [(f"{a}.z_v", f"{b}.z_v", factor) for a, b, factor in OBJECTIVE_PAIRS if {f"{a}.z_v", f"{b}.z_v"} <= set(feats)]
            pairs += [(a, b, SHUFFLED_FACTOR) for a, b in shuffled.items()]
            pairs += [(a, b, MAIN_PAIR_FACTORS[pca_role(b)]) for a in feats if a.split(".")[0] in FUSED_ROLES for b in frozen]
            out += [self._paired(rows, a, b, t, "objective", factor) for a, b, factor in pairs for t in targets]
        return self._with_mean(out, "objective") + self._paired_mean(out, "objective")

    def sigreg_ablation(self) -> list[dict]:
        """The joint-SIGReg ablation: z_v (and z) of `kepler` against `nojsig`, the same recipe without
        SIGReg(z): ridge R^2 per main target, RankMe, and the paired bootstrap of kepler - nojsig on z_v."""
        out = []
        for rows in self.robots.values():
            pairs = [(f"kepler.{lat}", f"{NO_JOINT_SIGREG}.{lat}") for lat in ("z_v", "z")]
            for a, b in (p for p in pairs if set(p) <= set(rows.features)):
                for feature in (a, b):
                    out += [self._r2(rows, feature, t, "sigreg_ablation") for t in main_targets(rows)]
                    out.append({**rankme_record(rows, feature), "experiment": "sigreg_ablation"})
                out += [self._paired(rows, a, b, t, "sigreg_ablation", "joint SIGReg") for t in main_targets(rows)]
        return self._with_mean(out, "sigreg_ablation") + self._paired_mean(out, "sigreg_ablation")

    def triplet(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            held = rows.held_out
            for feature in main_features(rows.features):
                tiers = [triplet_accuracy(x[held], rows.scene[held], rows.frame_index[held], rows.group[held], seed=s)
                         for s, x in enumerate(rows.features[feature])]
                for tier in tiers[0]:
                    out.append({**make_record(feature, tier, rows.robot, "triplet_acc", [t[tier][0] for t in tiers],
                                          n_triplets=tiers[0][tier][1]), "experiment": "triplet"})
        return self._with_mean(out, "triplet")

    def retrieval(self) -> list[dict]:
        out = []
        for rows in self.robots.values():
            target = "ee" if "ee" in rows.targets else main_targets(rows)[0]
            y, held = rows.targets[target], rows.held_out
            for feature in main_features(rows.features):
                recalls = [retrieval_recall(x[rows.train], y[rows.train], x[held], y[held]) for x in rows.features[feature]]
                for k in recalls[0]:
                    out.append({**make_record(feature, target, rows.robot, f"recall@{k}", [r[k] for r in recalls],
                                          pool=int(held.sum()), chance=k / int(held.sum())), "experiment": "retrieval"})
        return out

    def run(self, experiments=EXPERIMENTS) -> list[dict]:
        unknown = sorted(set(experiments) - set(EXPERIMENTS))
        if unknown:
            raise ValueError(f"unknown experiments {unknown}; choose from {list(EXPERIMENTS)}")
        return [rec for name in EXPERIMENTS if name in experiments for rec in getattr(self, name)()]
