"""Scripted contact-rich motions: per task, operational-space waypoints drawn per episode from its own rng.

A script reads the scene (object, handle or dirt positions) and returns waypoints (world position of the
gripper site, gripper command, seconds to get there). `follow` turns them into one OSC target per control
step along a minimum-jerk profile (smooth, so free motion loads the wrist with little inertia); the
orientation is held at the reset's (gripper pointing down). Contact comes from the physics:

- Lift: reach above the cube, descend, grasp, lift, then set it down and press it onto the table.
- Door: rise, reach above the handle, descend, grasp, pull the handle along the door's arc past its hinge
  limit (0.4 rad), so the arm pulls against the stop.
- Wipe: reach above the dirt path, press the wiping head below the table surface, wipe along the path, lift.

The rng is seeded from (task, seed) only, so every arm runs the same draws in a scene.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

OPEN, CLOSE = -1.0, 1.0  # robosuite's gripper command


@dataclass(frozen=True)
class Waypoint:
    pos: np.ndarray  # [3] world frame, m (the gripper site)
    grip: float  # OPEN or CLOSE (ignored by a tool without fingers)
    seconds: float  # time to reach it from the previous waypoint


def _site(env, name: str) -> np.ndarray:
    return env.sim.data.site_xpos[env.sim.model.site_name2id(name)].copy()


def lift(env, start: np.ndarray, rng: np.random.Generator) -> list[Waypoint]:
    cube = env.sim.data.body_xpos[env.cube_body_id].copy()
    grasp = cube + [*rng.uniform(-0.005, 0.005, 2), rng.uniform(-0.01, 0.0)]
    above = grasp + [0, 0, rng.uniform(0.08, 0.14)]
    lifted = grasp + [*rng.uniform(-0.03, 0.03, 2), rng.uniform(0.12, 0.2)]
    press = np.array([*lifted[:2], grasp[2] - rng.uniform(0.01, 0.03)])  # below the set-down height: pushes on the table
    t = rng.uniform(0.8, 1.2, 6)
    return [Waypoint(above, OPEN, 1.2 * t[0]), Waypoint(grasp, OPEN, t[1]), Waypoint(grasp, CLOSE, 0.5),
            Waypoint(lifted, CLOSE, 1.2 * t[2]), Waypoint(press, CLOSE, t[3]), Waypoint(press, CLOSE, 0.5 * t[4]),
            Waypoint(press, OPEN, 0.3), Waypoint(press + [0, 0, 0.1], OPEN, t[5])]


def door(env, start: np.ndarray, rng: np.random.Generator) -> list[Waypoint]:
    handle = _site(env, env.door.important_sites["handle"])
    hinge = env.sim.model.joint_name2id(env.door.joints[0])
    anchor, axis = env.sim.data.xanchor[hinge].copy(), env.sim.data.xaxis[hinge].copy()
    grasp = handle + [rng.uniform(-0.01, 0.01), 0, rng.uniform(-0.005, 0.005)]
    height = rng.uniform(0.08, 0.12)
    rise = np.array([*start[:2], grasp[2] + height])  # over the handle's height first: no sweep through it
    t = rng.uniform(0.8, 1.2, 4)
    waypoints = [Waypoint(rise, OPEN, t[0]), Waypoint(grasp + [0, 0, height], OPEN, t[1]), Waypoint(grasp, OPEN, t[2]),
                 Waypoint(grasp, CLOSE, 0.5)]
    # Positive hinge angles open the door: the handle moves on the circle about the hinge axis (Rodrigues).
    for angle in np.linspace(0, rng.uniform(0.45, 0.6), 5)[1:]:
        r = grasp - anchor
        turned = r * np.cos(angle) + np.cross(axis, r) * np.sin(angle) + axis * (axis @ r) * (1 - np.cos(angle))
        waypoints.append(Waypoint(anchor + turned, CLOSE, 0.5 * t[3]))
    return [*waypoints, Waypoint(waypoints[-1].pos, CLOSE, 0.5)]


def wipe(env, start: np.ndarray, rng: np.random.Generator) -> list[Waypoint]:
    body = env.sim.model.body_name2id
    dirt = np.array([env.sim.data.body_xpos[body(m.root_body)] for m in env.model.mujoco_arena.markers])
    path = dirt[:: max(1, len(dirt) // int(rng.integers(6, 10)))]  # the markers lie along the dirt path, in order
    depth = rng.uniform(0.01, 0.03)  # below the surface: the controller presses the head onto the table
    first = path[0] - [0, 0, depth]
    t = rng.uniform(0.8, 1.2, 3)
    return [Waypoint(first + [0, 0, rng.uniform(0.06, 0.1) + depth], OPEN, 1.2 * t[0]), Waypoint(first, OPEN, t[1]),
            *(Waypoint(p - [0, 0, depth], OPEN, rng.uniform(0.3, 0.5)) for p in path[1:]),
            Waypoint(path[-1] + [0, 0, 0.1], OPEN, t[2])]


SCRIPTS: dict[str, Callable[..., list[Waypoint]]] = {"Lift": lift, "Door": door, "Wipe": wipe}


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: 0 -> 1 with zero velocity and acceleration at both ends."""
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def follow(start: np.ndarray, waypoints: list[Waypoint], hz: int) -> Iterator[tuple[np.ndarray, float]]:
    """One (target position [3], gripper command) per control step at `hz`, waypoint after waypoint."""
    here = np.asarray(start, float)
    for wp in waypoints:
        n = max(1, round(wp.seconds * hz))
        for s in min_jerk(np.arange(1, n + 1) / n):
            yield here + s * (wp.pos - here), wp.grip
        here = np.asarray(wp.pos, float)


def duration_steps(waypoints: list[Waypoint], hz: int) -> int:
    return sum(max(1, round(wp.seconds * hz)) for wp in waypoints)
