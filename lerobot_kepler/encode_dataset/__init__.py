"""`kepler-encode-dataset`: add a frozen Kepler latent as a feature of any LeRobot dataset.

    kepler-encode-dataset --dataset PATH --encoder DIR_OR_REPO --out PATH \
        [--camera KEY] [--as observation.environment_state] [--latent z_v|z|z_state] [--tokens] [--patch-grid K]
        [--drop-cameras] [--overwrite]

The output is a new LeRobotDataset v3 whose every feature, episode, task and video file is the source's,
plus one float32 vector per frame (with stats, so LeRobot's normaliser works) that ACT and Diffusion
consume as `observation.environment_state`; `--tokens` adds the frame's M Kepler tokens
(`observation.kepler_tokens` [M, d], whose mean is z_v) and `--patch-grid K` the backbone's patch grid
pooled to K x K (`observation.kepler_patch_grid` [K*K, D_v]), for policies that read tokens. `plan` checks the arguments, `encode` computes the latents
resumably (`store`), `write` assembles the dataset with LeRobot's `dataset_tools`, `run` chains them.
`encode_dataset` is imported lazily so that the CLI reports a bad argument before loading LeRobot's writer.
"""

from lerobot_kepler._lazy import lazy_exports

_EXPORTS = {"encode_dataset": "lerobot_kepler.encode_dataset.run"}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
