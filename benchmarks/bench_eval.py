"""Benchmark of evaluation rollouts: policy steps/s against the raw env step + render rate.

    .venv/bin/python benchmarks/bench_eval.py [--task drawer-open-v3] [--steps 100] [--rounds 3] [--batch 8]
                                              [--precision auto|bf16|fp32]
                                              [--device cpu|cuda] [--no-cull] [--components 16]

A policy on the default encoder architecture (ViT-Ti/16 at 112 px, random weights: speed does
not depend on training; ``--precision auto`` as the default ``policy.embed_bf16``; the head reads
``--components`` principal components of the embedding, 16 as the default
``policy.embed_components``, 0 for the whole embedding) acts on every
rendered frame through the evaluation harness (:func:`run_episodes`, ``--batch`` envs stepping
together, as an evaluation worker does with ``sim.eval_batch``). The raw rate steps the same
envs with zero actions and renders, without any policy, in the same process: one env for the
one-env rollout, all of them in turn for the batched one (switching between envs' GL contexts
costs the raw loop too). Both use one core (torch threads 1, Mesa ``LP_NUM_THREADS=1``, as
evaluation workers do). Raw and rollout rates are measured in turn ``--rounds`` times; the
printed ratios are the medians of the rounds' ratios.

Each round also times the encoder alone on one chunk of the envs' frames (``embed_frozen``, as
the rollout calls it), so that the batched rollout's time per step splits into the env step +
render, the embedding, and the rest (policy MLP, GMM draws, harness). The ceiling printed last,
raw / (raw + embedding) per step, is the ratio a harness with no other cost at all would reach
with this encoder on this machine, and rollout / ceiling how close the harness comes to it.

``--device cuda`` puts the policy (encoder included) on the GPU, frames going up as uint8 each
step; the envs step and render as always (MuJoCo on the CPU, EGL on the GPU's driver where
there is one). On the project's 2-core CPUs (AMD EPYC, float32, ``grid2kp``) the ViT-Ti forward
costs about 1.5x an env step + render since the renderer culls what the camera cannot see
(7.9 ms against 5.0 ms on hammer; 7.2 ms unculled), so the ceiling there is about 0.4x.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("LP_NUM_THREADS", "1")  # as in evaluation workers (before Mesa loads)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import hrp_pipeline  # noqa: E402,F401  (headless GL before mujoco)
from hrp_pipeline.encoders.vit import vit  # noqa: E402
from hrp_pipeline.policy.policy import BCPolicy  # noqa: E402
from hrp_pipeline.precision import describe, resolve_bf16  # noqa: E402
from hrp_pipeline.sim.evaluate import close_envs, run_episodes  # noqa: E402
from hrp_pipeline.sim.metaworld_env import make_env  # noqa: E402


def rollout_rate(envs: list, policy: BCPolicy, steps: int) -> float:
    start = time.perf_counter()
    results = run_episodes(envs, policy, list(range(1, len(envs) + 1)), horizon=steps)
    return sum(r.steps for r in results) / (time.perf_counter() - start)


def raw_rate(envs: list, steps: int) -> float:
    """Zero actions, every env in turn (as the batched rollout steps them), rendering each step."""
    for i, env in enumerate(envs):
        env.reset(seed=i + 1)
    zero = np.zeros(4, np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        for env in envs:
            env.step(zero)
    return steps * len(envs) / (time.perf_counter() - start)


def _synchronise(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def embed_ms_per_frame(envs: list, policy: BCPolicy, repeats: int = 20) -> float:
    """The frozen encoder on one chunk of the envs' frames, as a rollout step embeds them."""
    frames = [env.reset(seed=i + 1)["image"] for i, env in enumerate(envs)]
    device = policy.action_low.device
    x = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).to(device)
    policy.embed_frozen(x)
    _synchronise(device)
    start = time.perf_counter()
    for _ in range(repeats):
        policy.embed_frozen(x)
    _synchronise(device)
    return (time.perf_counter() - start) / repeats / len(frames) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--steps", type=int, default=100, help="steps per env and round")
    parser.add_argument("--rounds", type=int, default=3, help="raw and rollout measured in turn, this many times")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=8, help="envs stepping together (sim.eval_batch)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (evaluation workers use 1)")
    parser.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="auto",
                        help="embedding precision, as policy.embed_bf16 (auto: bf16 where the device has it natively)")
    parser.add_argument("--device", default="cpu", help="where the policy runs: cpu | cuda")
    parser.add_argument("--no-cull", action="store_true",
                        help="draw every mesh, also those outside the view (the same frames, slower: make_env's cull)")
    parser.add_argument("--pool", default="grid2kp", help="how the embedding is read (encoder.pool: cls | mean | grid2 | grid2kp)")
    parser.add_argument("--components", type=int, default=16,
                        help="principal components the head reads (policy.embed_components; 0: the whole embedding)")
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: this torch build or machine has no CUDA device")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    encoder = vit("tiny", image_size=112)
    encoder.pool = args.pool
    bf16 = resolve_bf16({"auto": "auto", "bf16": True, "fp32": False}[args.precision], device)
    try:  # BCPolicy checks the number of components against the embedding's width
        policy = BCPolicy(encoder.out_dim, 4, 4, encoder=encoder, embed_bf16=bf16, embed_components=args.components)
    except ValueError as error:
        parser.error(f"--components {args.components}: {error}")
    policy.fit_projection(torch.randn(64, encoder.out_dim))  # speed does not depend on the fit either
    policy.fit_normaliser(np.random.default_rng(0).normal(size=(16, 4)), np.random.default_rng(1).uniform(-1, 1, (16, 4)))
    policy.to(device).eval()
    envs = [make_env(args.task, seed=0, image_size=args.image_size, cull=not args.no_cull) for _ in range(args.batch)]
    rates: dict[str, list[float]] = {"raw 1": [], "single": [], "raw n": [], "batched": [], "embed": []}
    try:
        policy.act_batch([envs[0].reset(seed=0)], [None])  # warm up (and make the bf16 copy)
        # Each round measures a raw rate right before the rollout it is compared with, so that
        # a load change on a busy machine shifts both; the ratios are the rounds' medians.
        for _ in range(args.rounds):
            rates["raw 1"].append(raw_rate(envs[:1], args.steps))
            rates["single"].append(rollout_rate(envs[:1], policy, args.steps))
            rates["raw n"].append(raw_rate(envs, args.steps))
            rates["batched"].append(rollout_rate(envs, policy, args.steps))
            rates["embed"].append(embed_ms_per_frame(envs, policy))
    finally:
        close_envs(envs)
    median = {k: float(np.median(v)) for k, v in rates.items()}
    ratio_single = float(np.median(np.divide(rates["single"], rates["raw 1"])))
    ratio_batched = float(np.median(np.divide(rates["batched"], rates["raw n"])))
    print(f"{args.task}, {args.image_size}x{args.image_size} frames{' (unculled)' if args.no_cull else ''}, "
          f"torch threads {args.threads}, "
          f"embedding ({args.pool}, head reads {args.components or 'all'} components) in {describe(bf16, device)}; "
          f"medians of {args.rounds} rounds")
    print(f"raw env step + render, 1 env:               {median['raw 1']:7.1f} steps/s")
    print(f"evaluation rollout, 1 env:                  {median['single']:7.1f} steps/s = {ratio_single:.2f} x the raw rate")
    print(f"raw env step + render, {args.batch} envs in turn:     {median['raw n']:7.1f} steps/s")
    print(f"evaluation rollout, {args.batch} envs batched:        {median['batched']:7.1f} steps/s = "
          f"{ratio_batched:.2f} x the raw rate of the same {args.batch} envs")
    raw_ms, rollout_ms, embed_ms = 1e3 / median["raw n"], 1e3 / median["batched"], median["embed"]
    print(f"per batched step: env step + render {raw_ms:.2f} ms, rollout {rollout_ms:.2f} ms = embedding "
          f"{embed_ms:.2f} ms ({args.batch}-frame chunks) + the rest {rollout_ms - raw_ms - embed_ms:.2f} ms")
    ceiling = raw_ms / (raw_ms + embed_ms)
    print(f"ceiling with this encoder, raw / (raw + embedding): {ceiling:.2f} x the raw rate; "
          f"the harness reaches {ratio_batched / ceiling:.2f} of it")


if __name__ == "__main__":
    main()
