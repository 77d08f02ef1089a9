"""EMA target: momentum schedule and the update rule target <- m target + (1 - m) online."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from lerobot_kepler.training.ema import ema_update, make_target, momentum_at

from .. import tolerances as tol


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
def test_momentum_goes_from_start_to_end_monotonically(schedule):
    values = [momentum_at(s, 100, 0.996, 1.0, schedule) for s in range(101)]
    assert values[0] == pytest.approx(0.996) and values[-1] == pytest.approx(1.0)
    assert all(b >= a for a, b in zip(values, values[1:]))
    assert momentum_at(50, 100, schedule=schedule) == pytest.approx(0.998)


def test_update_is_the_convex_combination_and_target_is_frozen():
    online = nn.Linear(4, 3)
    target = make_target(online)
    assert not any(p.requires_grad for p in target.parameters())
    before = {k: v.clone() for k, v in target.state_dict().items()}
    with torch.no_grad():
        for p in online.parameters():
            p.add_(1.0)
    ema_update(target, online, momentum=0.9)

    def expected(k):
        """The rule as written, and how far a float32 evaluation of it in another form (lerp: t + w (o - t)) may lie:
        the weights 0.9 and 0.1 rounded to float32, three operations on either side, of terms within |t| + |o|."""
        t, o = before[k], online.state_dict()[k]
        return 0.9 * t + 0.1 * o, tol.rounded(t.abs().max() + o.abs().max(), torch.float32, roundings=8).item()

    for k, v in target.state_dict().items():
        torch.testing.assert_close(v, expected(k)[0], rtol=0, atol=expected(k)[1], msg=k)
    after = target.weight.clone()
    ema_update(target, online, momentum=1.0)  # m = 1 freezes the target
    assert torch.equal(target.weight, after)
