"""Robot schemas: per robot type its DOF, sensors, id, and the validity masks they imply.

The built-in table lives in `schemas/robots.json`; users declare further robots in a JSON file of the
same form (`register_robots_file`, or a path in the `KEPLER_ROBOTS` environment variable).

A user file may not silently change a built-in robot (e.g. `ur5` with `dof: 7` would train on its padding
joint as if it were real): redefining one with other values is an error, unless the file lists it under
`"_override_builtin": ["ur5"]`; then the change is logged as a WARNING naming every changed field.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np

from lerobot_kepler.spec.features import EE_WINDOW_ROWS, MAX_JOINTS

logger = logging.getLogger(__name__)

OVERRIDE_KEY = "_override_builtin"  # a user file's list of built-in robots it deliberately redefines
MOTOR_ROWS = MAX_JOINTS + 1  # rows 0..6 joints, row 7 gripper
MOTOR_CHANNELS = 3  # joint row: [sin q, cos q, symlog dq]; gripper row: [symlog width, -, -]
GRIPPER_ROW = MAX_JOINTS


@dataclass(frozen=True)
class RobotSchema:
    name: str
    robot_id: int
    dof: int
    joint_velocity: bool
    force_sensor: bool
    # Valid ranges (optional; the invalid-state monitor's out-of-range corruption reads them):
    # per-joint [lo, hi] in rad, and the gripper's full stroke (opening width) in m.
    joint_limits_rad: tuple[tuple[float, float], ...] | None = None
    gripper_stroke_m: float | None = None

    def motor_mask(self) -> np.ndarray:
        """Validity of the 8x3 motor grid, [8, 3] bool (True = valid)."""
        mask = np.zeros((MOTOR_ROWS, MOTOR_CHANNELS), dtype=bool)
        mask[: self.dof, 0:2] = True
        mask[: self.dof, 2] = self.joint_velocity
        mask[GRIPPER_ROW, 0] = True
        return mask

    def ee_allowed(self) -> np.ndarray:
        """Rows of the ee block this robot can ever fill, [13] bool: none without a F/T sensor."""
        return np.full((EE_WINDOW_ROWS,), self.force_sensor, dtype=bool)


_REGISTRY: dict[str, RobotSchema] = {}
_BUILTIN: dict[str, RobotSchema] = {}


def _parse(table: dict, source: str) -> dict[str, RobotSchema]:
    parsed = {}
    for name, entry in table.items():
        if name.startswith("_"):
            continue
        try:
            schema = RobotSchema(
                name=name,
                robot_id=int(entry["robot_id"]),
                dof=int(entry["dof"]),
                joint_velocity=bool(entry["joint_velocity"]),
                force_sensor=bool(entry["force_sensor"]),
                joint_limits_rad=tuple((float(lo), float(hi)) for lo, hi in entry["joint_limits_rad"]) if "joint_limits_rad" in entry else None,
                gripper_stroke_m=float(entry["gripper_stroke_m"]) if "gripper_stroke_m" in entry else None,
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: robot {name!r} needs robot_id, dof, joint_velocity, force_sensor ({err})") from err
        if not 1 <= schema.dof <= MAX_JOINTS:
            raise ValueError(f"{source}: robot {name!r} has dof={schema.dof}, must be within 1..{MAX_JOINTS}")
        if schema.joint_limits_rad is not None and len(schema.joint_limits_rad) != schema.dof:
            raise ValueError(f"{source}: robot {name!r} has {len(schema.joint_limits_rad)} joint_limits_rad for dof={schema.dof}")
        parsed[name] = schema
    return parsed


def _check_builtin(schemas: dict[str, RobotSchema], overrides, source: str) -> None:
    """ValueError when `schemas` change a built-in robot not named in the file's OVERRIDE_KEY list; a WARNING when named."""
    if not isinstance(overrides, list) or not all(isinstance(n, str) for n in overrides):
        raise ValueError(f"{source}: {OVERRIDE_KEY} must be a list of built-in robot names, got {overrides!r}")
    unknown = sorted(set(overrides) - set(_BUILTIN))
    if unknown:
        raise ValueError(f"{source}: {OVERRIDE_KEY} names {unknown}, which are not built-in robots ({sorted(_BUILTIN)})")
    for name, schema in schemas.items():
        builtin = _BUILTIN.get(name)
        changed = [f.name for f in fields(RobotSchema) if builtin is not None and getattr(schema, f.name) != getattr(builtin, f.name)]
        if not changed:
            continue
        diff = ", ".join(f"{k} {getattr(builtin, k)!r} -> {getattr(schema, k)!r}" for k in changed)
        if name not in overrides:
            raise ValueError(f"{source}: redefines built-in robot {name!r} ({diff}); list it in \"{OVERRIDE_KEY}\": "
                             f"[\"{name}\"] to override it on purpose, or give the robot another name")
        logger.warning("WARNING: %s overrides built-in robot %r: %s; datasets of %r are read with the new schema",
                       source, name, diff, name)


def _register(schemas: dict[str, RobotSchema], source: str) -> None:
    for name, schema in schemas.items():
        clash = [s.name for s in _REGISTRY.values() if s.robot_id == schema.robot_id and s.name != name]
        if clash:
            raise ValueError(f"{source}: robot {name!r} reuses robot_id {schema.robot_id} of {clash[0]!r}")
        _REGISTRY[name] = schema


def register_robots_file(path: str | os.PathLike) -> None:
    """Declare further robots from a JSON file shaped like `schemas/robots.json`."""
    path = Path(path)
    _ensure_loaded()
    try:
        table = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: cannot read robot schema file ({err})") from err
    if not isinstance(table, dict):
        raise ValueError(f"{path}: a robot schema file is a JSON object {{name: schema}}, got {type(table).__name__}")
    schemas = _parse(table, str(path))
    _check_builtin(schemas, table.get(OVERRIDE_KEY, []), str(path))
    _register(schemas, str(path))


def _ensure_loaded() -> None:
    if not _REGISTRY:
        _load_builtin()


def _load_builtin() -> None:
    text = resources.files("lerobot_kepler.spec").joinpath("schemas/robots.json").read_text()
    builtin = _parse(json.loads(text), "lerobot_kepler/spec/schemas/robots.json")
    _register(builtin, "built-in")
    _BUILTIN.update(builtin)
    if extra := os.environ.get("KEPLER_ROBOTS"):
        register_robots_file(extra)


def get_robot(robot_type: str) -> RobotSchema:
    _ensure_loaded()
    try:
        return _REGISTRY[robot_type]
    except KeyError:
        raise KeyError(
            f"unknown robot_type {robot_type!r}; known: {sorted(_REGISTRY)}. "
            "Declare it in a robot schema file (see lerobot_kepler/spec/schemas/robots.json)."
        ) from None


def known_robots() -> dict[str, RobotSchema]:
    _ensure_loaded()
    return dict(_REGISTRY)
