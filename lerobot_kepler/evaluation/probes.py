"""Read-outs fit on train rows of a frozen feature (paper, "Robot-state recovery" and "State read-out").

- `RidgeProbe`: ridge regression on standardised features (alpha = 10), closed form in float64,
  unpenalised intercept; the paper's standard linear probe.
- `MLPProbe`: two hidden layers of 512 (ReLU), trained to convergence: a fixed number of full
  epochs (default 300) with no early stopping. Inputs standardised and clipped at +-10 std (the
  paper's storage-table note: the full-context z carries rare extreme activations); targets
  standardised on train rows.
- `LogisticProbe`: L2-regularised logistic regression on standardised features (LBFGS), for the
  gripper open/closed classification.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

RIDGE_ALPHA = 10.0
MLP_HIDDEN = 512
MLP_EPOCHS = 300
INPUT_CLIP_STD = 10.0


class Standardiser:
    """Per-column mean/std fit on train rows; constant columns map to 0."""

    def fit(self, x: np.ndarray) -> Standardiser:
        x = np.asarray(x, dtype=np.float64)
        self.mean = x.mean(0)
        std = x.std(0)
        self.std = np.where(std > 1e-12, std, 1.0)
        return self

    def transform(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.std

    def inverse(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=np.float64) * self.std + self.mean


def _check_rows(x, y, what: str) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or len(x) != len(y) or len(x) < 2:
        raise ValueError(f"{what}: need [N, D] features with N >= 2 matching {len(y)} target rows, got {x.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError(f"{what}: features or targets hold non-finite values")
    return x, y


class RidgeProbe:
    """Ridge on standardised features. fit([N, D], [N, T]) then predict([M, D]) -> [M, T]."""

    def __init__(self, alpha: float = RIDGE_ALPHA):
        self.alpha = alpha

    def fit(self, x, y) -> RidgeProbe:
        x, y = _check_rows(x, y, "ridge probe")
        y2 = y.reshape(len(y), -1)
        self.scaler = Standardiser().fit(x)
        xs = self.scaler.transform(x)
        self.y_mean = y2.mean(0)
        yc = y2 - self.y_mean
        n, d = xs.shape
        if n >= d:  # primal: (X'X + a I) W = X'Y
            self.coef = np.linalg.solve(xs.T @ xs + self.alpha * np.eye(d), xs.T @ yc)
        else:  # dual form is cheaper and identical: W = X' (XX' + a I)^-1 Y
            self.coef = xs.T @ np.linalg.solve(xs @ xs.T + self.alpha * np.eye(n), yc)
        self._target_shape = y.shape[1:]
        return self

    def predict(self, x) -> np.ndarray:
        pred = self.scaler.transform(x) @ self.coef + self.y_mean
        return pred.reshape((len(pred),) + self._target_shape)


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
        xs = np.clip(self.x_scaler.transform(x), -INPUT_CLIP_STD, INPUT_CLIP_STD)
        return torch.as_tensor(xs, dtype=torch.float32)

    def fit(self, x, y) -> MLPProbe:
        x, y = _check_rows(x, y, "MLP probe")
        y2 = y.reshape(len(y), -1)
        self.x_scaler, self.y_scaler = Standardiser().fit(x), Standardiser().fit(y2)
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
        pred = self.y_scaler.inverse(self.model(self._inputs(x)).double().numpy())
        return pred.reshape((len(pred),) + self._target_shape)


class LogisticProbe:
    """Binary logistic regression on standardised features with an L2 penalty `l2` * ||w||^2 / 2N.
    fit([N, D], [N] bool) then decision_function([M, D]) -> [M] logits, predict -> [M] bool."""

    def __init__(self, l2: float = RIDGE_ALPHA, max_iter: int = 200):
        self.l2, self.max_iter = l2, max_iter

    def fit(self, x, labels) -> LogisticProbe:
        x, labels = _check_rows(x, labels, "logistic probe")
        if len(np.unique(labels)) < 2:
            raise ValueError("logistic probe: train rows hold a single class")
        self.scaler = Standardiser().fit(x)
        xs = torch.as_tensor(self.scaler.transform(x))
        yt = torch.as_tensor(labels, dtype=torch.float64)
        w = torch.zeros(xs.shape[1], dtype=torch.float64, requires_grad=True)
        b = torch.zeros((), dtype=torch.float64, requires_grad=True)
        opt = torch.optim.LBFGS([w, b], max_iter=self.max_iter, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = nn.functional.binary_cross_entropy_with_logits(xs @ w + b, yt)
            loss = loss + self.l2 * (w * w).sum() / (2 * len(xs))
            loss.backward()
            return loss

        opt.step(closure)
        self.w, self.b = w.detach().numpy(), float(b.detach())
        return self

    def decision_function(self, x) -> np.ndarray:
        return self.scaler.transform(x) @ self.w + self.b

    def predict(self, x) -> np.ndarray:
        return self.decision_function(x) > 0
