"""MetaWorld render cost: ms per env step of LeRobot's renderer and of the `kepler_metaworld` fast path.

Rows: LeRobot's own MetaworldEnv (480x480, MuJoCo's default 4096² shadow map, 4x MSAA), the
`kepler_metaworld` env with the default renderer and with its fast path (no shadow map, no MSAA, no
reflections) at several sizes, and physics alone. The figure is the fast path at the env's default
128 px beside LeRobot's env. The load average before and after is recorded: timings on a busy machine
are comparable only as ratios.

    python -m bench.metaworld_render [--task reach-v3] [--steps 30]
"""

from __future__ import annotations

import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from lerobot_kepler.cli_args import ArgumentParser, add_list, positive_int

LEROBOT = "lerobot MetaworldEnv (default renderer)"
FAST = "kepler_metaworld fast (no shadow map, MSAA, reflections)"
SIZES = (480, 128, 64)


def _ms_per_step(env, steps: int, rng) -> float:
    env.reset(seed=0)
    env.step(rng.uniform(-1, 1, 4).astype(np.float32))  # first render builds the GL context
    start = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    return (time.perf_counter() - start) / steps * 1000


def rows(task: str, steps: int, sizes=SIZES) -> list[dict]:
    from lerobot.envs.metaworld import MetaworldEnv

    from lerobot_env_kepler.kepler_metaworld import KeplerMetaworldEnv

    rng = np.random.default_rng(0)
    out = []
    lerobot_env = MetaworldEnv(task, obs_type="pixels_agent_pos")
    out.append({"path": LEROBOT, "size": 480, "ms_per_step": _ms_per_step(lerobot_env, steps, rng)})
    inner = lerobot_env._env
    start = time.perf_counter()
    for _ in range(steps):
        inner.step(rng.uniform(-1, 1, 4).astype(np.float32))
    out.append({"path": "physics only (no render)", "size": 0, "ms_per_step": (time.perf_counter() - start) / steps * 1000})
    lerobot_env.close()
    for fast in (False, True):
        for size in sizes:
            env = KeplerMetaworldEnv(task, size=size, fast_render=fast)
            label = FAST if fast else "kepler_metaworld, default renderer"
            out.append({"path": label, "size": size, "ms_per_step": _ms_per_step(env, steps, rng)})
            env.close()
    return out


def run(task: str = "reach-v3", steps: int = 30, sizes=SIZES) -> dict:
    from lerobot_env_kepler.constants import DEFAULT_SIZE  # the plugin package registers with LeRobot on import
    from lerobot_env_kepler.kepler_metaworld import canonical_task

    load_before = os.getloadavg()[0]
    table = rows(canonical_task(task), steps, sizes)
    reference = next(r["ms_per_step"] for r in table if r["path"] == LEROBOT)
    fast = next(r["ms_per_step"] for r in table if r["path"] == FAST and r["size"] == DEFAULT_SIZE)
    figures = [{"what": f"MetaWorld ms per env step, kepler_metaworld fast {DEFAULT_SIZE} px vs LeRobot's env 480 px",
                "figure": round(fast, 1), "reference": round(reference, 1), "ratio": f"{reference / fast:.1f}x faster"}]
    return {"task": task, "steps": steps, "mujoco_gl": os.environ["MUJOCO_GL"], "load_avg_1min_before": load_before,
            "load_avg_1min_after": os.getloadavg()[0], "rows": table, "figures": figures}


def main(argv: list[str] | None = None) -> int:
    p = ArgumentParser(prog="python -m bench.metaworld_render", description=__doc__)
    add_list(p, "--task", default=["reach-v3"], metavar="TASK", help="MetaWorld MT1 task(s), each timed in turn")
    p.add_argument("--steps", type=positive_int, default=30, help="timed env steps per row")
    args = p.parse_args(argv)
    for task in args.task:
        result = run(task, args.steps)
        print(f"{task}: MUJOCO_GL={result['mujoco_gl']}, load {result['load_avg_1min_before']:.1f} -> {result['load_avg_1min_after']:.1f}")
        for r in result["rows"]:
            print(f"  {r['path']:<58} {r['size']:>4} px  {r['ms_per_step']:7.1f} ms/step")
        print(json.dumps(result["figures"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
