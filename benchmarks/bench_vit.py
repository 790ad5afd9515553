"""Benchmark of the ViT encoders: images/s for forward and forward+backward, fp32 and bf16.

    .venv/bin/python benchmarks/bench_vit.py [--sizes tiny small base] [--image-size 224]
                                             [--batch 8] [--seconds 5] [--iters N] [--threads N]

Per ViT size (random weights), on the CPU: forward only (``torch.inference_mode``) in fp32 and
under bf16 autocast; forward+backward with only the LayerNorm parameters trainable (the paper's
HRP fine-tuning) and with all parameters trainable (its "all weights" ablation, and the policy
stage's end-to-end fine-tuning), each in fp32 and bf16; and the ratio of the two backward
throughputs (LayerNorm-only / full). Each measurement runs 2 warm-up iterations, then times a
fixed number of iterations: ``--iters``, or as many as one timed calibration iteration says
fit in ``--seconds`` (at least 3).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import time

import torch

from hrp_pipeline.encoders.vit import expected_layernorm_parameters, layernorm_parameters, vit

WARMUP = 2
MIN_ITERS = 3
_SHORT = {"tiny": "Ti", "small": "S", "base": "B"}


def _autocast(bf16: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()


def _step(model: torch.nn.Module, x: torch.Tensor, backward: bool, bf16: bool) -> None:
    if not backward:
        with torch.inference_mode(), _autocast(bf16):
            model(x)
        return
    model.zero_grad(set_to_none=True)
    with _autocast(bf16):
        out = model(x)
    out.float().square().mean().backward()


def images_per_second(model, x, backward: bool, bf16: bool, seconds: float, iters: int | None) -> float:
    for _ in range(WARMUP):
        _step(model, x, backward, bf16)
    if iters is None:
        start = time.perf_counter()
        _step(model, x, backward, bf16)
        iters = max(MIN_ITERS, math.ceil(seconds / (time.perf_counter() - start)))
    start = time.perf_counter()
    for _ in range(iters):
        _step(model, x, backward, bf16)
    return iters * x.shape[0] / (time.perf_counter() - start)


def set_trainable(model, layernorm_only: bool) -> int:
    for p in model.parameters():
        p.requires_grad_(not layernorm_only)
    if layernorm_only:
        params = layernorm_parameters(model)
        assert len(params) == expected_layernorm_parameters(model.depth, model.pre_norm), len(params)
        for p in params:
            p.requires_grad_(True)
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", choices=["tiny", "small", "base"], default=["tiny", "small", "base"])
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=5.0, help="time budget per measurement")
    parser.add_argument("--iters", type=int, default=None, help="fixed timed iterations (overrides --seconds)")
    parser.add_argument("--threads", type=int, default=None,
                        help="intra-op threads (default: torch's). On a machine busy with other work, "
                             "fewer threads than cores avoids OpenMP stalls that distort the numbers")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads on {os.cpu_count()} CPUs "
          f"(load average {load} before the run), batch {args.batch}, {args.image_size}x{args.image_size}, images/s")
    columns = ["fwd fp32", "fwd bf16", "LN-only fp32", "LN-only bf16", "full fp32", "full bf16",
               "LN/full fp32", "LN/full bf16"]
    print(f"{'model':<8}" + "".join(f"{c:>14}" for c in columns))
    for size in args.sizes:
        model = vit(size, image_size=args.image_size)
        x = torch.randn(args.batch, 3, args.image_size, args.image_size)
        rates = {}
        for bf16 in (False, True):
            rates["fwd", bf16] = images_per_second(model, x, False, bf16, args.seconds, args.iters)
        for mode in ("LN-only", "full"):
            set_trainable(model, layernorm_only=mode == "LN-only")
            for bf16 in (False, True):
                rates[mode, bf16] = images_per_second(model, x, True, bf16, args.seconds, args.iters)
        values = [rates["fwd", False], rates["fwd", True], rates["LN-only", False], rates["LN-only", True],
                  rates["full", False], rates["full", True]]
        ratios = [rates["LN-only", bf16] / rates["full", bf16] for bf16 in (False, True)]
        name = f"ViT-{_SHORT[size]}/{model.patch_size}"
        print(f"{name:<8}" + "".join(f"{v:>14.1f}" for v in values) + "".join(f"{r:>13.2f}x" for r in ratios),
              flush=True)


if __name__ == "__main__":
    main()
