"""RH20T to LeRobotDataset v3 (`kepler-convert-rh20t`, or `python -m converters.rh20t`; the API is `convert.convert`)."""

PROG = "kepler-convert-rh20t"  # the converter's command: its messages and its writer lock name it
