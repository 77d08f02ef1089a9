"""robosuite demonstrations with real contact physics: every Kepler stream, F/T from each arm's wrist sensor.

- `record` (+ `__main__`): scripted contact-rich motions as LeRobotDataset v3 (`python -m converters.robosuite`).
- `sim`: the robosuite env (operational-space control at 100 Hz) and the Kepler streams read from its MuJoCo state.
- `wrench`: the wrist F/T sensor's reading with the tool's static load removed (the "zeroed" reading).
- `scripts`: the per-task waypoint motions (Lift, Door, Wipe), randomised per episode.
- `splits`: the group split by scene (task, seed), shared by every arm.
"""

PROG = "kepler-record-robosuite"  # the recorder's command: its messages and its writer lock name it
