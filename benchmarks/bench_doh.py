"""Benchmark of the plain-torch 100DOH detector: frames/s at the demo's scale, batch 1 vs batched.

    .venv/bin/python benchmarks/bench_doh.py [--frames N] [--batch B] [--height 480 --width 640]
                                             [--post-nms 300] [--threads N]

Random weights (``HandObjectNet`` with the public ``TEST`` settings: 300 RoIs per frame, each
pooled twice, unpadded and padded, and run through ResNet-101's layer4), textured random
frames resized as the demo does (shorter side 600, longer at most 1000). One warm-up call, then
``--frames`` frames through :class:`DohRunner` at batch 1 and at ``--batch``, on the CPU, with
the ratio of the two rates. When a GPU is present the same on CUDA in fp32, bf16 and fp16
autocast, with the largest absolute difference of the detection rows against fp32 (rows are
compared where both runs return the same number; a differing count is printed instead).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from hrp_pipeline.detect.doh_net import (
    DohRunner,
    HandObjectNet,
    RunnerConfig,
    image_scale,
)


def frames_like_video(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        base = np.stack([xx * 255 / w, yy * 255 / h, (xx + yy + 30 * i) % 255], -1) * 0.7
        out.append(np.clip(base + rng.normal(0, 15, (h, w, 3)), 0, 255))
    return np.stack(out).astype(np.uint8)


def rate(runner: DohRunner, frames: np.ndarray) -> tuple[float, list]:
    runner.detect(frames[: runner.config.batch_size])  # warm-up (oneDNN / cuDNN plans)
    if runner.device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    dets = runner.detect(frames)
    if runner.device.type == "cuda":
        torch.cuda.synchronize()
    return len(frames) / (time.perf_counter() - start), dets


def max_abs_diff(a: list, b: list) -> str:
    worst, mismatched = 0.0, 0
    for (h1, o1), (h2, o2) in zip(a, b):
        for x, y in ((h1, h2), (o1, o2)):
            if x.shape != y.shape:
                mismatched += 1
            elif len(x):
                worst = max(worst, float(np.abs(x - y).max()))
    return f"max |diff| {worst:.4g}" + (f", {mismatched} arrays with another row count" if mismatched else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2, help="timed frames per setting")
    parser.add_argument("--batch", type=int, default=2, help="batched setting's batch size")
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--post-nms", type=int, default=300, help="RoIs per frame (public TEST value 300)")
    parser.add_argument("--threads", type=int, default=None, help="intra-op threads (default: torch's)")
    parser.add_argument("--no-cpu", action="store_true", help="skip the CPU measurements")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = HandObjectNet(post_nms_top_n=args.post_nms)
    frames = frames_like_video(args.frames, args.height, args.width)
    factor = image_scale(args.height, args.width)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads on {os.cpu_count()} CPUs (load average {load}); "
          f"{args.frames} frames {args.height}x{args.width} -> blob {round(args.height * factor)}x{round(args.width * factor)}, "
          f"{args.post_nms} RoIs/frame, score threshold 0.5")
    if not args.no_cpu:
        r1, _ = rate(DohRunner(net, RunnerConfig(device="cpu", batch_size=1)), frames)
        rb, _ = rate(DohRunner(net, RunnerConfig(device="cpu", batch_size=args.batch)), frames)
        print(f"cpu fp32: batch 1 {r1:.3f} frames/s, batch {args.batch} {rb:.3f} frames/s, ratio {rb / r1:.2f}x", flush=True)
    if torch.cuda.is_available():
        print(f"cuda: {torch.cuda.get_device_name()}")
        ref = None
        for mode in ("none", "bf16", "fp16"):
            r1, _ = rate(DohRunner(net, RunnerConfig(device="cuda", batch_size=1, autocast=mode)), frames)
            rb, dets = rate(DohRunner(net, RunnerConfig(device="cuda", batch_size=args.batch, autocast=mode)), frames)
            diff = "" if ref is None else ", vs fp32 " + max_abs_diff(ref, dets)
            ref = dets if ref is None else ref
            print(f"cuda {'fp32' if mode == 'none' else mode}: batch 1 {r1:.2f} frames/s, batch {args.batch} "
                  f"{rb:.2f} frames/s, ratio {rb / r1:.2f}x{diff}", flush=True)


if __name__ == "__main__":
    main()
