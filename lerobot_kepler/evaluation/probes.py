"""Read-outs fit on train rows of a frozen feature (paper, "Robot-state recovery" and "State read-out").

- `ridge_probe` (lerobot_kepler.metrics, shared with the trainer's health log): scikit-learn
  `Pipeline(StandardScaler, Ridge(alpha=10))`, the paper's standard linear probe.
- `MLPProbe`: two hidden layers of 512 (ReLU), trained to convergence: a fixed number of full
  epochs (default 300) with no early stopping (sklearn's MLPRegressor has no fixed-epoch,
  no-early-stopping mode with these inputs clipped). Inputs standardised and clipped at +-10 std (the
  paper's storage-table note: the full-context z carries rare extreme activations); targets
  standardised on train rows.
- `early_stopped_mlp_probe`: the paper's under-trained read-out ("two hidden layers of 512, early
  stopping, at most 200 iterations"): scikit-learn `MLPRegressor(early_stopping=True, max_iter=200)`
  on standardised inputs, predicting standardised targets (`TransformedTargetRegressor`).
- `logistic_probe`: `Pipeline(StandardScaler, LogisticRegression)` with an L2 penalty of strength
  alpha = 10 on the mean log-loss (||w||^2 / 2N scale), for the gripper open/closed classification.

tests/evaluation/test_sklearn_equivalence.py holds the closed forms these replaced and checks them.
"""

from __future__ import annotations

import numpy as np
import torch
from sklearn.compose import TransformedTargetRegressor
from sklearn.linear_model import LogisticRegression
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from torch import nn

from lerobot_kepler.metrics import RIDGE_ALPHA
MLP_HIDDEN = 512
MLP_EPOCHS = 300
ES_MLP_MAX_ITER = 200  # the paper's early-stopped read-out: "at most 200 iterations"
INPUT_CLIP_STD = 10.0


def _check_rows(x, y, what: str) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or len(x) != len(y) or len(x) < 2:
        raise ValueError(f"{what}: need [N, D] features with N >= 2 matching {len(y)} target rows, got {x.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError(f"{what}: features or targets hold non-finite values")
    return x, y


def logistic_probe(alpha: float = RIDGE_ALPHA, max_iter: int = 1000, tol: float = 1e-10) -> Pipeline:
    """Binary logistic regression: fit([N, D], [N] bool); decision_function -> [M] logits."""
    return make_pipeline(StandardScaler(), LogisticRegression(alpha=alpha, max_iter=max_iter, tol=tol))


def early_stopped_mlp_probe(seed: int = 0, hidden: int = MLP_HIDDEN, max_iter: int = ES_MLP_MAX_ITER) -> TransformedTargetRegressor:
    """fit([N, D], [N, T]); predict([M, D]) -> [M, T]. Early stopping holds out sklearn's default 10% of
    the train rows as its validation set (never held-out rows)."""
    mlp = MLPRegressor(hidden_layer_sizes=(hidden, hidden), early_stopping=True, max_iter=max_iter, random_state=seed)
    return TransformedTargetRegressor(regressor=make_pipeline(StandardScaler(), mlp), transformer=StandardScaler())


class _MLP(nn.Module):
    def __init__(self, d_in: int, d_out: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, d_out)
        )

    def forward(self, x):
        return self.net(x)


class MLPProbe:
    """Two hidden layers of `hidden`, AdamW, `epochs` full passes (no early stopping), MSE on
    standardised targets. fit([N, D], [N, T]) then predict([M, D]) -> [M, T]."""

    def __init__(self, hidden: int = MLP_HIDDEN, epochs: int = MLP_EPOCHS, lr: float = 1e-3,
                 weight_decay: float = 1e-4, batch_size: int = 256, seed: int = 0):
        self.hidden, self.epochs, self.lr = hidden, epochs, lr
        self.weight_decay, self.batch_size, self.seed = weight_decay, batch_size, seed

    def _inputs(self, x) -> torch.Tensor:
        xs = np.clip(self.x_scaler.transform(np.asarray(x, dtype=np.float64)), -INPUT_CLIP_STD, INPUT_CLIP_STD)
        return torch.as_tensor(xs, dtype=torch.float32)

    def fit(self, x, y) -> MLPProbe:
        x, y = _check_rows(x, y, "MLP probe")
        y2 = y.reshape(len(y), -1)
        self.x_scaler, self.y_scaler = StandardScaler().fit(x), StandardScaler().fit(y2)
        inputs = self._inputs(x)
        targets = torch.as_tensor(self.y_scaler.transform(y2), dtype=torch.float32)
        gen = torch.Generator().manual_seed(self.seed)
        torch.manual_seed(self.seed)
        self.model = _MLP(inputs.shape[1], targets.shape[1], self.hidden)
        opt = torch.optim.AdamW(self.model.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        self.model.train()
        for _ in range(self.epochs):
            for batch in torch.randperm(len(inputs), generator=gen).split(self.batch_size):
                loss = nn.functional.mse_loss(self.model(inputs[batch]), targets[batch])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        self.model.eval()
        self._target_shape = y.shape[1:]
        return self

    @torch.no_grad()
    def predict(self, x) -> np.ndarray:
        pred = self.y_scaler.inverse_transform(self.model(self._inputs(x)).double().numpy())
        return pred.reshape((len(pred),) + self._target_shape)
