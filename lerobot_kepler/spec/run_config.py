"""What a training run's recorded config means to whoever compares runs.

kepler-train writes its whole `TrainConfig` as TRAIN_CONFIG beside pretrained_model/ (kepler-pretrain-backbone
writes its own, pretrain_config.json). NON_RESULT_FIELDS are the settings that do not change the trained
weights: where the run writes (out, cache), progress bars, resuming, checkpoint spacing. Both trainers leave
them out of their checkpoint fingerprint, so a resumed run may differ in them, and evaluation.matching leaves
them out when it asks whether two encoders were trained alike. They sit on the ground floor because the
trainers and evaluation, two rooms that never import each other, both read them.
"""

TRAIN_CONFIG = "train_config.json"
NON_RESULT_FIELDS = frozenset({"out", "cache", "progress", "resume", "checkpoint_every", "overwrite"})
