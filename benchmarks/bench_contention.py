"""Benchmark of the stages' steps on a shared CPU: alone and beside competing CPU-bound processes.

    .venv/bin/python benchmarks/bench_contention.py [--steps mae hrp policy embed doh]
                                                    [--competitors 0 1 2] [--seconds 4] [--openmp pipeline libgomp]
                                                    [--spin 3000]

Each step is what a stage repeats, at the default params (ViT-Ti/16 at 112 px, grid2 pooling):

- ``mae``: one MAE pre-training step (base_encoder), batch 32, in the stage's main process;
- ``hrp``: one HRP fine-tuning step (pretrain), LayerNorms and heads trainable, batch 32;
- ``policy``: one behaviour-cloning step of the GMM head on frozen embeddings (train_policy), batch 64;
- ``embed``: the evaluation's embedding of ``sim.eval_batch`` = 8 live frames (evaluate);
- ``doh``: one 100DOH forward of a 128 x 128 frame (detect with ``detector: doh``, random weights).

Every step runs with the threads its stage gives it (:mod:`hrp_pipeline.threads`, ``threads: auto``):
the main-process steps (mae, hrp) all the cores, the worker steps (policy, embed, doh) their
share of a pool of two (``*.workers: 2``). Each measurement is a fresh process (so that
OpenMP's environment applies): 2 warm-up steps, then steps for ``--seconds``; the figure is the
median step time. Competitors are plain CPU-bound Python loops, one core each. Printed: the
median in ms alone and the ratio beside each number of competitors (target: at most 2.5x beside
one; 2x is a fair share of two cores), in float32 and bfloat16, with the CPU's bf16 capability.
``--openmp`` picks OpenMP's waiting: ``pipeline`` (the default: what every command decides at
its start, :func:`hrp_pipeline.threads.openmp_defaults`: ``OMP_WAIT_POLICY=PASSIVE`` when the
machine is busy, libgomp's default when quiet), ``short`` (a short spin, ``GOMP_SPINCOUNT`` =
``--spin``, 3,000 by default: the pipeline's busy-machine choice before), ``libgomp`` (libgomp's own
default, 300,000 spins), ``passive`` (``OMP_WAIT_POLICY=PASSIVE`` always: sleep at once).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

STEPS = ("mae", "hrp", "policy", "embed", "doh")
#: Steps that run in a stage's main process (all of its cores); the others run in a pool of two.
MAIN_PROCESS = ("mae", "hrp")
POOL = 2
WARMUP = 2


def _build(step: str, bf16: bool) -> Callable[[], None]:
    """One step of ``step``, ready to call (models with random weights, fixed inputs)."""
    import contextlib

    import torch

    from hrp_pipeline.encoders.vit import vit

    torch.manual_seed(0)
    autocast = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if bf16 else contextlib.nullcontext
    if step == "doh":
        import numpy as np

        from hrp_pipeline.detect.doh_net import DohRunner, HandObjectNet, RunnerConfig

        runner = DohRunner(HandObjectNet(), RunnerConfig(device="cpu", batch_size=1,
                                                         autocast="bf16" if bf16 else "none"))
        frame = np.random.default_rng(0).integers(0, 255, (1, 128, 128, 3), dtype=np.uint8)
        return lambda: runner.detect(frame)
    encoder = vit("tiny", image_size=112)
    encoder.pool = "grid2"
    if step == "embed":
        frames = torch.randn(8, 3, 112, 112)

        def embed() -> None:
            with torch.inference_mode(), autocast():
                encoder(frames)
        return embed
    if step == "policy":
        from hrp_pipeline.policy.gmm import GMMHead

        head = torch.nn.Sequential(torch.nn.Linear(encoder.out_dim + 39, 256), torch.nn.ReLU())
        gmm = GMMHead(256, 4)
        optimiser = torch.optim.Adam([*head.parameters(), *gmm.parameters()], lr=1e-4)
        features, actions = torch.randn(64, encoder.out_dim + 39), torch.rand(64, 4) * 2 - 1

        def policy() -> None:
            optimiser.zero_grad(set_to_none=True)
            (-gmm.log_prob(head(features), actions.clamp(-0.99, 0.99)).mean()).backward()
            optimiser.step()
        return policy
    images = torch.randn(32, 3, 112, 112)
    if step == "mae":
        from hrp_pipeline.pretrain.mae import MAE, random_masking

        model = MAE(encoder)
        optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)
        keep, mask = random_masking(encoder.num_patches, 32, 0.75, torch.Generator().manual_seed(0))

        def mae() -> None:
            optimiser.zero_grad(set_to_none=True)
            with autocast():
                loss = model(images, keep, mask, images.clamp(0, 1))
            loss.backward()
            optimiser.step()
        return mae
    from hrp_pipeline.pretrain.hrp import AffordanceHeads, HRPModel, Lambdas, hrp_loss, select_trainable

    model = HRPModel(encoder, AffordanceHeads(encoder.out_dim))
    optimiser = torch.optim.AdamW([*select_trainable(model, "layernorm"), *model.heads.parameters()], lr=1e-4)
    batch = {"contact": torch.rand(32, 10), "hand": torch.rand(32, 2), "object": torch.rand(32, 4),
             **{f"{k}_mask": torch.ones(32) for k in ("contact", "hand", "object")}}

    def hrp() -> None:
        optimiser.zero_grad(set_to_none=True)
        with autocast():
            loss, _ = hrp_loss(model(images), batch, Lambdas(0.005, 0.5, 0.05))
        loss.backward()
        optimiser.step()
    return hrp


def _child(step: str, bf16: bool, seconds: float, openmp: str, spin: int) -> None:
    """Measure one step in this (fresh) process and print its median step time as JSON."""
    from hrp_pipeline import threads

    for key in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY"):  # decided here, before torch loads, as a command does
        os.environ.pop(key, None)
    if openmp == "pipeline":
        threads.openmp_defaults()
    elif openmp == "short":
        os.environ["GOMP_SPINCOUNT"] = str(spin)
    elif openmp == "passive":
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"

    n = threads.configure(threads.AUTO) if step in MAIN_PROCESS else threads.for_workers(POOL)
    if step not in MAIN_PROCESS:
        threads.apply(n)  # as parallel's worker start does
    run = _build(step, bf16)
    for _ in range(WARMUP):
        run()
    times = []
    stop = time.perf_counter() + seconds
    while time.perf_counter() < stop or len(times) < 3:
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    print(json.dumps({"ms": 1000 * statistics.median(times), "steps": len(times), "threads": n}))


def _measure(step: str, bf16: bool, seconds: float, competitors: int, openmp: str, spin: int) -> dict:
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(competitors)]
    try:
        time.sleep(0.5)  # the competitors are running when the measured process starts
        out = subprocess.run([sys.executable, __file__, "--child", step, "--bf16", str(int(bf16)), "--openmp", openmp,
                              "--seconds", str(seconds), "--spin", str(spin)],
                             capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", nargs="+", choices=STEPS, default=list(STEPS))
    parser.add_argument("--competitors", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--seconds", type=float, default=4.0, help="timed seconds per measurement")
    parser.add_argument("--precisions", nargs="+", choices=["fp32", "bf16"], default=["fp32", "bf16"])
    parser.add_argument("--openmp", nargs="+", choices=["pipeline", "short", "libgomp", "passive"],
                        default=["pipeline"],
                        help="OpenMP waiting of the measured process (default: the pipeline's own)")
    parser.add_argument("--spin", type=int, default=3000, help="GOMP_SPINCOUNT of --openmp short")
    parser.add_argument("--child", choices=STEPS, help=argparse.SUPPRESS)
    parser.add_argument("--bf16", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(args.child, bool(args.bf16), args.seconds, args.openmp[0], args.spin)
        return
    import torch

    from hrp_pipeline import precision, threads

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"torch {torch.__version__}, {threads.available_cores()} cores (load average {load} before the run); "
          f"CPU: {precision.describe(True)}")
    print("median step time alone (ms), and the ratio beside N competing CPU-bound processes")
    others = [c for c in args.competitors if c != 0]
    header = f"{'step':<8}{'precision':>10}{'openmp':>10}{'threads':>8}{'alone ms':>10}" + "".join(
        f"{f'beside {c}':>10}" for c in others)
    print(header)
    worst = 0.0
    for step in args.steps:
        for name in args.precisions:
            for wait in args.openmp:
                alone = _measure(step, name == "bf16", args.seconds, 0, wait, args.spin)
                ratios = [_measure(step, name == "bf16", args.seconds, c, wait, args.spin)["ms"] / alone["ms"]
                          for c in others]
                if 1 in others:
                    worst = max(worst, ratios[others.index(1)])
                print(f"{step:<8}{name:>10}{wait:>10}{alone['threads']:>8}{alone['ms']:>10.1f}"
                      + "".join(f"{r:>9.2f}x" for r in ratios), flush=True)
    if 1 in others:
        print(f"worst ratio beside one competitor: {worst:.2f}x (target <= 2.5x)")


if __name__ == "__main__":
    main()
