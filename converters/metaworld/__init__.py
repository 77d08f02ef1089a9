"""MetaWorld (LeRobot's `lerobot[metaworld]` env) for closed-loop evaluation of Kepler features.

- `env`: the `kepler_metaworld` env plugin (`--env.discover_packages_path=converters.metaworld`).
- `record` (+ `__main__`): scripted-expert demonstrations as LeRobotDataset v3 (`python -m converters.metaworld`).
- `splits`: the seed-grouped train/test split of the demonstrations (`splits.csv`).
- `latent_tap`: a processor step recording the latent a policy received during `lerobot-eval`.
- `render_bench`: ms per step of LeRobot's renderer and the fast path (`python -m converters.metaworld.render_bench`).

LeRobot's plugin loader imports every submodule of this package, so none of them runs work on import.
"""
