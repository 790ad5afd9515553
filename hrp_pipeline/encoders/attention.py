"""Which ``scaled_dot_product_attention`` kernel the ViT and MAE's decoder may run (docs/design.md,
"Attention on the CPU")."""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext

import torch
from torch.nn.attention import SDPBackend, sdpa_kernel

__all__ = ["attention_kernels"]


def attention_kernels(x: torch.Tensor) -> AbstractContextManager:
    """Where ``scaled_dot_product_attention`` of ``x``'s queries may run: PyTorch's math kernel on a
    CPU while autograd records (training), else PyTorch's choice.

    At this project's sequence lengths (13-50 tokens) the CPU flash kernel PyTorch picks is the
    faster forward, but its backward took 78 ms of a 225 ms bf16 MAE step of the default; with the
    math kernel the step is 1.38x faster (docs/design.md, "Attention on the CPU"). Embedding
    without gradients (policies, evaluation, the probe) keeps the flash kernel. ``sdpa_kernel``
    sets a process-wide flag: an embedding on another thread during a training step would run
    the math kernel too (slower, the same values to float rounding); nothing here does that.
    """
    if x.requires_grad and x.device.type == "cpu":
        return sdpa_kernel(SDPBackend.MATH)
    return nullcontext()
