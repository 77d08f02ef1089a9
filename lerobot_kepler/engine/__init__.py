"""The training engine both trainers stand on, the encoder's (`training/`) and the backbone pretraining's
(`pretraining/`): the resumable epoch runner (loop.py), exact-resume checkpoints (checkpoint.py) and the
precision rule and optimiser of one step (step.py). It imports no trainer."""
