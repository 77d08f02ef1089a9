"""The equal wall-clock budget: each policy gets the steps its measured training rate buys in a fixed time.

A user with one machine and an hour trains a faster policy for more steps. steps = floor(T r / b) for a
budget of T seconds, r samples/s (lerobot-train's own timers: update + data time per step, the warm-up
window dropped) and batch size b; process start, dataset loading and checkpoint saving are outside T.
"""

from __future__ import annotations

import math


def wall_clock_steps(samples_per_s: float, batch_size: int, budget_s: float) -> int:
    """The training steps that `budget_s` seconds buy at `samples_per_s` (at least 1)."""
    if not samples_per_s > 0 or not budget_s > 0 or batch_size < 1:
        raise ValueError(f"wall-clock budget: rate {samples_per_s}, batch {batch_size}, budget {budget_s}: all must be > 0")
    return max(1, math.floor(budget_s * samples_per_s / batch_size))
