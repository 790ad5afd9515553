"""Image batches for the encoder: one resize, so training and acting preprocess alike."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def resize_square(images: torch.Tensor, size: int) -> torch.Tensor:
    """(B, C, H, W) float images to (B, C, size, size): bilinear, antialiased; as is if already that size."""
    if images.shape[-2:] == (size, size):
        return images
    return F.interpolate(images, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
