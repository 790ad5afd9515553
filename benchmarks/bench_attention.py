"""Benchmark of the CPU attention kernels: an MAE training step and an embedding, flash against math.

    .venv/bin/python benchmarks/bench_attention.py [--rounds 3] [--steps 10] [--precision bf16|fp32]

The default base encoder's MAE step (ViT-Ti/16 at 112 px, batch 32, 75% masked, so 13 tokens in
the encoder and 50 in the decoder, AdamW, bf16 autocast by default) and a no-grad embedding of 8
frames (bf16 weights, 50 tokens, one thread, as an evaluation worker embeds), each with
``scaled_dot_product_attention`` forced to PyTorch's flash kernel and to its math kernel, in turns
over ``--rounds`` rounds. It prints the median ms per call of each and the ratios flash / math
(above 1: math is faster). :func:`hrp_pipeline.encoders.attention.attention_kernels` takes the math
kernel where gradients are recorded on a CPU and leaves embedding to PyTorch's choice (flash):
this benchmark is the measurement behind that rule (docs/design.md, "Attention on the CPU").
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import statistics
import time
from unittest import mock

import torch
from torch.nn.attention import SDPBackend, sdpa_kernel

from hrp_pipeline.pretrain.mae import MAE, random_masking

vit_module = importlib.import_module("hrp_pipeline.encoders.vit")  # the package's `vit` is the factory
mae_module = importlib.import_module("hrp_pipeline.pretrain.mae")

KERNELS = {"flash": SDPBackend.FLASH_ATTENTION, "math": SDPBackend.MATH}


def _forced(kernel: str):
    """Every attention call in the block runs ``kernel``: the project's own rule switched off where
    vit.py and mae.py call it (each module holds its own name for it)."""
    stack = contextlib.ExitStack()
    stack.enter_context(sdpa_kernel(KERNELS[kernel]))
    for module in (vit_module, mae_module):
        stack.enter_context(mock.patch.object(module, "attention_kernels", lambda x: contextlib.nullcontext()))
    return stack


def _ms(fn, iters: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - start) / iters * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=10, help="MAE steps (and 5x as many embeddings) per timing")
    parser.add_argument("--precision", choices=["bf16", "fp32"], default="bf16")
    args = parser.parse_args()
    bf16 = args.precision == "bf16"
    torch.manual_seed(0)
    encoder = vit_module.vit("tiny", image_size=112)
    model = MAE(encoder, 128, 2, 4, True)
    optimizer = torch.optim.AdamW(model.parameters(), lr=5e-4, betas=(0.9, 0.95), weight_decay=0.05)
    pixels = torch.rand(32, 3, 112, 112)
    keep, mask = random_masking(encoder.num_patches, 32, 0.75, torch.Generator().manual_seed(0))

    def mae_step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext():
            loss = model(encoder.normalise(pixels), keep, mask, pixels)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    embedder = vit_module.vit("tiny", image_size=112).eval()
    embedder.pool = "grid2kp"
    frames = torch.rand(8, 3, 112, 112)
    if bf16:
        embedder, frames = embedder.to(torch.bfloat16), frames.to(torch.bfloat16)

    def embed() -> None:
        with torch.inference_mode():
            embedder(frames)

    threads = torch.get_num_threads()
    times: dict[tuple[str, str], list[float]] = {}
    for round_ in range(args.rounds):
        for kernel in KERNELS:
            with _forced(kernel):
                torch.set_num_threads(threads)
                times.setdefault(("mae step", kernel), []).append(_ms(mae_step, args.steps))
                torch.set_num_threads(1)
                times.setdefault(("embed 8 frames", kernel), []).append(_ms(embed, 5 * args.steps))
        print(f"round {round_ + 1}: " + ", ".join(f"{what} {kernel} {ms[-1]:.1f} ms"
                                                  for (what, kernel), ms in times.items()), flush=True)
    torch.set_num_threads(threads)
    print(f"{args.precision}, MAE step on {threads} threads, embedding on 1 thread; medians of {args.rounds} rounds:")
    for what in ("mae step", "embed 8 frames"):
        flash, math_ = (statistics.median(times[(what, k)]) for k in KERNELS)
        print(f"  {what}: flash {flash:.1f} ms, math {math_:.1f} ms, flash / math {flash / math_:.2f}x")


if __name__ == "__main__":
    main()
