"""`python -m converters.metaworld.render_bench [--task reach-v3] [--steps 30] [--out FILE.json]`: ms per env step.

Rows: LeRobot's own MetaworldEnv (480x480, MuJoCo's default 4096² shadow map, 4x MSAA), the same
renderer at smaller sizes, the `kepler_metaworld` fast path (no shadow map, no MSAA, no reflections)
at several sizes, and physics alone. Prints the CPU model and the load average: timings on a busy
machine are not comparable.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from lerobot.envs.metaworld import MetaworldEnv

from converters.metaworld.env import KeplerMetaworldEnv, canonical_task


def _ms_per_step(env, steps: int, rng) -> float:
    env.reset(seed=0)
    env.step(rng.uniform(-1, 1, 4).astype(np.float32))  # first render builds the GL context
    start = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    return (time.perf_counter() - start) / steps * 1000


def bench(task: str, steps: int) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    lerobot_env = MetaworldEnv(task, obs_type="pixels_agent_pos")
    rows.append({"path": "lerobot MetaworldEnv (default renderer)", "size": 480, "ms_per_step": _ms_per_step(lerobot_env, steps, rng)})
    inner = lerobot_env._env
    start = time.perf_counter()
    for _ in range(steps):
        inner.step(rng.uniform(-1, 1, 4).astype(np.float32))
    rows.append({"path": "physics only (no render)", "size": 0, "ms_per_step": (time.perf_counter() - start) / steps * 1000})
    lerobot_env.close()
    for fast in (False, True):
        for size in (480, 128, 64):
            env = KeplerMetaworldEnv(task, size=size, fast_render=fast)
            label = "kepler_metaworld fast (no shadow map, MSAA, reflections)" if fast else "kepler_metaworld, default renderer"
            rows.append({"path": label, "size": size, "ms_per_step": _ms_per_step(env, steps, rng)})
            env.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m converters.metaworld.render_bench", description=__doc__)
    p.add_argument("--task", default="reach-v3")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    load_before = os.getloadavg()[0]
    rows = bench(canonical_task(args.task), args.steps)
    info = {"cpu": cpu_model(), "cpus": os.cpu_count(), "load_avg_1min_before": load_before,
            "load_avg_1min_after": os.getloadavg()[0], "mujoco_gl": os.environ["MUJOCO_GL"], "task": args.task, "rows": rows}
    print(f"{info['cpu']} x{info['cpus']}, MUJOCO_GL={info['mujoco_gl']}, load {load_before:.1f} -> {info['load_avg_1min_after']:.1f}")
    for r in rows:
        print(f"  {r['path']:<58} {r['size']:>4} px  {r['ms_per_step']:7.1f} ms/step")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(info, f, indent=1)
    return 0


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return "unknown"


if __name__ == "__main__":
    raise SystemExit(main())
