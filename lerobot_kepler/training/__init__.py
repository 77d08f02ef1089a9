"""Training of the Kepler encoder: feature cache, objective (eq. (2) + SIGReg), EMA target, trainer."""
