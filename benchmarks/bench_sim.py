"""Benchmark of the MetaWorld envs: raw step rate, and step + render rate per image size.

    .venv/bin/python benchmarks/bench_sim.py [--task assembly-v3] [--steps 200] [--raw-steps 2000]
                                             [--sizes 128 224]

Every rate is the scripted expert driving the env (reset at the horizon). "fast" is the
project's rendering (no MSAA, no shadows, no reflections, meshes outside the view culled);
"unculled" the same without the culling (the same frames: tests/sim/test_metaworld_env.py), shown
as the fast / unculled ratio; "default" is MetaWorld's own visual settings (4x MSAA, shadows,
reflections), shown for comparison as the fast / default ratio.
One env at a time, each closed and collected before the next (why: the "Rendering" item of
:mod:`hrp_pipeline.sim.metaworld_env`).
"""

from __future__ import annotations

import argparse
import gc
import time
import warnings

import numpy as np

from hrp_pipeline.sim.experts import expert_policy
from hrp_pipeline.sim.metaworld_env import TASKS, make_env


def _rate(step, reset, n_steps: int, horizon: int) -> float:
    """Steps/s of ``step(state) -> state`` over ``n_steps`` steps (a few warm-up steps first)."""
    state = reset()
    for _ in range(5):
        state = step(state)
    state, t, start = reset(), 0, time.perf_counter()
    for _ in range(n_steps):
        state = step(state)
        t += 1
        if t == horizon:
            state, t = reset(), 0
    return n_steps / (time.perf_counter() - start)


def raw_rate(task: str, n_steps: int) -> float:
    """Expert + MetaWorld step, no rendering at all."""
    env = make_env(task, seed=0, image_size=32)
    policy, mw = expert_policy(task), env.mw_env

    def step(state):
        return mw.step(np.clip(policy.get_action(state), -1, 1).astype(np.float32))[0]

    try:
        return _rate(step, lambda: mw.reset()[0], n_steps, env.max_episode_steps)
    finally:
        env.close()
        del env, mw
        gc.collect()


def render_rate(task: str, size: int, fast: bool, n_steps: int, cull: bool = True) -> float:
    """Expert + SimEnv step, which renders one frame per step."""
    env = make_env(task, seed=0, image_size=size, fast_render=fast, cull=cull)
    policy = expert_policy(task)

    def step(state):
        obs = env.step(np.clip(policy.get_action(state), -1, 1))[0]
        return obs["state"]

    try:
        return _rate(step, lambda: env.reset()["state"], n_steps, env.max_episode_steps)
    finally:
        env.close()
        del env
        gc.collect()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="assembly-v3", choices=TASKS)
    parser.add_argument("--steps", type=int, default=200, help="steps per rendering configuration")
    parser.add_argument("--raw-steps", type=int, default=2000)
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 224])
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
    start = time.perf_counter()
    env = make_env(args.task, seed=0, image_size=32)
    build = time.perf_counter() - start
    env.close()
    del env
    gc.collect()
    print(f"{args.task}: env build {build:.2f} s")
    print(f"raw step (expert + env, no rendering): {raw_rate(args.task, args.raw_steps):8.1f} steps/s")
    for size in args.sizes:
        fast = render_rate(args.task, size, True, args.steps)
        unculled = render_rate(args.task, size, True, args.steps, cull=False)
        default = render_rate(args.task, size, False, args.steps)
        print(
            f"step + render {size}x{size}: fast {fast:7.1f} steps/s, unculled {unculled:7.1f} steps/s, "
            f"MetaWorld default {default:6.1f} steps/s (fast / unculled = {fast / unculled:.2f}x, "
            f"fast / default = {fast / default:.1f}x)"
        )


if __name__ == "__main__":
    main()
