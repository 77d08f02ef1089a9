"""MetaWorld demonstrations (LeRobot's `lerobot[metaworld]` env) for closed-loop evaluation of Kepler features.

- `record` (+ `__main__`): scripted-expert demonstrations as LeRobotDataset v3 (`kepler-record-metaworld`, or `python -m converters.metaworld`),
  recorded through the `kepler_metaworld` env of the env plugin (lerobot_env_kepler).
- `splits`: the seed-grouped train/test split of the demonstrations (`splits.csv`).
"""

PROG = "kepler-record-metaworld"  # the recorder's command: its messages and its writer lock name it
