"""The read-out experiment (`--experiments mlp`): ridge, MLP to convergence and the paper's early-stopped
MLP, on a target with a known answer: y = x0^2 + x1^2 of standard-normal x is invisible to a linear
map (R^2 ~ 0 by symmetry) and learnable by an MLP."""

import numpy as np

from lerobot_kepler.evaluation.experiments import Runner
from lerobot_kepler.evaluation.probes import early_stopped_mlp_probe
from lerobot_kepler.evaluation.scoring import RobotRows
from lerobot_kepler.metrics import r2_score


def _rows(rng, n=450):
    x = rng.normal(size=(n, 6))
    y = (x[:, :1] ** 2 + x[:, 1:2] ** 2) + 0.1 * rng.normal(size=(n, 1))
    groups = np.repeat(np.arange(30), n // 30)
    return RobotRows("ur5", 6, {"ptvit": [x], "noise": [rng.normal(size=(n, 6))]}, {"motor": y}, groups % 4 == 0,
                     groups.astype(str), groups, np.tile(np.arange(n // 30), 30), None)


def test_early_stopped_mlp_reads_a_nonlinear_target_that_ridge_cannot():
    records = Runner({"ur5": _rows(np.random.default_rng(0))}, n_boot=50, mlp_epochs=30).run(["mlp"])
    r2 = {(r["feature"], r["probe"]): r["value"] for r in records if r["robot"] == "ur5"}
    assert abs(r2[("ptvit", "ridge")]) < 0.1
    assert r2[("ptvit", "mlp_es")] > 0.6 and r2[("ptvit", "mlp")] > 0.6
    assert all(r2[("noise", p)] < 0.1 for p in ("ridge", "mlp", "mlp_es"))  # the control: features unrelated to y


def test_early_stopping_stops_before_the_iteration_cap_when_there_is_nothing_to_learn():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(500, 4))
    learnable = early_stopped_mlp_probe(seed=0, hidden=64).fit(x[:400], np.sin(x[:400, :2]))
    assert r2_score(np.sin(x[400:, :2]), learnable.predict(x[400:])) > 0.5
    noise = early_stopped_mlp_probe(seed=0, hidden=64).fit(x[:400], rng.normal(size=(400, 2)))
    assert noise.regressor_[-1].n_iter_ < 50  # stopped by its validation score (10 stale epochs), not by max_iter = 200
