"""Benchmark of evaluation rollouts: policy steps/s against the raw env step + render rate.

    .venv/bin/python benchmarks/bench_eval.py [--task drawer-open-v3] [--steps 200] [--image-size 128]

A policy on the default encoder architecture (ViT-Ti/16 at 112 px, random weights: speed does
not depend on training) acts on every rendered frame through the evaluation harness; the raw
rate steps the same env with zero actions and renders, without any policy. Prints both rates
and their ratio.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import hrp_pipeline  # noqa: F401  (headless GL before mujoco)
from hrp_pipeline.encoders.vit import vit
from hrp_pipeline.policy.policy import BCPolicy
from hrp_pipeline.sim.metaworld_env import make_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (evaluation workers use 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    encoder = vit("tiny", image_size=112)
    policy = BCPolicy(encoder.embed_dim, 4, 4, encoder=encoder)
    policy.fit_normaliser(np.random.default_rng(0).normal(size=(16, 4)), np.random.default_rng(1).uniform(-1, 1, (16, 4)))
    policy.eval()
    env = make_env(args.task, seed=0, image_size=args.image_size)

    env.reset(seed=1)
    start = time.perf_counter()
    for _ in range(args.steps):
        env.step(np.zeros(4, np.float32))
    raw = args.steps / (time.perf_counter() - start)

    obs = env.reset(seed=1)
    start = time.perf_counter()
    for _ in range(args.steps):
        obs, *_ = env.step(policy.act(obs))
    rollout = args.steps / (time.perf_counter() - start)
    env.close()
    print(f"{args.task}, {args.image_size}x{args.image_size} frames, torch threads {args.threads}")
    print(f"raw env step + render:            {raw:7.1f} steps/s")
    print(f"evaluation rollout (policy acts): {rollout:7.1f} steps/s = {rollout / raw:.2f} x the raw rate")


if __name__ == "__main__":
    main()
