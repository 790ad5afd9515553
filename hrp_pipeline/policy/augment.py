"""Image augmentation for policy training: random resized crop, then random Gaussian blur.

docs/reference.md section 6 (robomimic / data4robotics): a random resized crop (area scale 0.9-1.0)
back to the input size, then a Gaussian blur with a kernel about 5% of the image side (11 at
224), then ImageNet normalisation (the encoder's :meth:`~VisionTransformer.normalise`, applied
by the policy, not here).

Pure torch (torchvision does not import beside torch 2.13.0, docs/reference.md section 8), on
``(B, 3, H, W)`` float batches in ``[0, 1]``, on any device. Every row gets its own crop box
and blur sigma, all drawn from the ``torch.Generator`` passed in (a CPU generator; the
parameters are drawn on the CPU and moved to the batch's device), so the same generator state
gives the same output.

Differences from torchvision's ``RandomResizedCrop`` / ``GaussianBlur``, on purpose:

- the aspect ``ratio`` is relative to the image's own aspect (1: the box has the image's shape,
  so resizing it back to the input size does not distort), not absolute;
- crop boxes are continuous (sub-pixel) and sampled directly inside the image (a box wider or
  taller than the image, possible only with ``ratio`` away from 1, is clipped to it) instead of
  integer boxes found by rejection sampling;
- the crop is resampled with bilinear interpolation (``grid_sample``; the box is never larger
  than the image, so this only ever enlarges and needs no antialiasing);
- the blur pads by reflection, as torchvision does, with one sigma per row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = [
    "AugmentConfig", "augment", "blur_kernel_size", "gaussian_blur", "random_crop_boxes",
    "random_resized_crop", "resized_crop",
]


@dataclass(frozen=True)
class AugmentConfig:
    """Crop area fraction and aspect-ratio ranges; blur on/off, kernel fraction, sigma range."""

    crop_scale: tuple[float, float] = (0.9, 1.0)
    crop_ratio: tuple[float, float] = (1.0, 1.0)
    blur: bool = True
    blur_fraction: float = 0.05
    blur_sigma: tuple[float, float] = (0.1, 2.0)

    def __post_init__(self) -> None:
        lo, hi = self.crop_scale
        if not 0 < lo <= hi <= 1:
            raise ValueError(f"crop_scale must satisfy 0 < low <= high <= 1, got {self.crop_scale}")
        lo, hi = self.crop_ratio
        if not 0 < lo <= hi:
            raise ValueError(f"crop_ratio must satisfy 0 < low <= high, got {self.crop_ratio}")
        if not 0 < self.blur_fraction < 1:
            raise ValueError(f"blur_fraction must be in (0, 1), got {self.blur_fraction}")
        lo, hi = self.blur_sigma
        if not 0 < lo <= hi:
            raise ValueError(f"blur_sigma must satisfy 0 < low <= high, got {self.blur_sigma}")


def _check_batch(images: torch.Tensor) -> None:
    if images.ndim != 4 or not images.is_floating_point():
        raise ValueError(f"expected a float (B, C, H, W) batch, got {images.dtype} {tuple(images.shape)}")


def _uniform(n: int, low: float, high: float, generator: torch.Generator | None) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=generator, dtype=torch.float64)


def random_crop_boxes(n: int, height: int, width: int, generator: torch.Generator | None,
                      scale: tuple[float, float] = (0.9, 1.0), ratio: tuple[float, float] = (1.0, 1.0)
                      ) -> torch.Tensor:
    """``(n, 4)`` float64 boxes ``(x0, y0, w, h)`` in pixels, inside a ``height x width`` image.

    Area ``s * H * W`` with ``s ~ U(scale)`` and aspect ``(w / h) / (W / H) = r`` with
    ``log r ~ U(log ratio)`` (torchvision's sampling, but the ratio is relative to the image's
    own aspect, so ``ratio = (1, 1)`` keeps it and a full-scale box is the whole image, square
    or not): ``w = W sqrt(s r)``, ``h = H sqrt(s / r)``, each clipped to the image; the corner
    is uniform over the positions that keep the box inside.
    """
    area = _uniform(n, *scale, generator)
    ratio_t = torch.exp(_uniform(n, math.log(ratio[0]), math.log(ratio[1]), generator))
    w = (width * torch.sqrt(area * ratio_t)).clamp(max=width)
    h = (height * torch.sqrt(area / ratio_t)).clamp(max=height)
    x0 = torch.rand(n, generator=generator, dtype=torch.float64) * (width - w)
    y0 = torch.rand(n, generator=generator, dtype=torch.float64) * (height - h)
    return torch.stack([x0, y0, w, h], dim=1)


def resized_crop(images: torch.Tensor, boxes: torch.Tensor, size: tuple[int, int] | None = None) -> torch.Tensor:
    """Crop row ``i`` to ``boxes[i] = (x0, y0, w, h)`` (pixels, continuous) and resize to ``size``.

    Pixel centres are at half-integers (``align_corners=False``): output pixel ``u`` of ``W_out``
    samples the input at ``x = x0 + (u + 0.5) * w / W_out - 0.5``, bilinearly. The full box
    ``(0, 0, W, H)`` at the input's own size is the identity (to rounding).
    """
    _check_batch(images)
    batch, channels, height, width = images.shape
    out_h, out_w = size if size is not None else (height, width)
    boxes = boxes.to(torch.float64)
    x0, y0, w, h = boxes.unbind(1)
    # Normalised coordinates: x_n = (2x + 1) / W - 1, so the box's centre and half-size give
    # the affine map from the output's [-1, 1] grid to the input's.
    theta = torch.zeros(batch, 2, 3, dtype=torch.float64)
    theta[:, 0, 0] = w / width
    theta[:, 0, 2] = (2 * x0 + w) / width - 1
    theta[:, 1, 1] = h / height
    theta[:, 1, 2] = (2 * y0 + h) / height - 1
    grid = F.affine_grid(theta, [batch, channels, out_h, out_w], align_corners=False)
    grid = grid.to(device=images.device, dtype=images.dtype)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="border", align_corners=False)


def random_resized_crop(images: torch.Tensor, generator: torch.Generator | None,
                        scale: tuple[float, float] = (0.9, 1.0), ratio: tuple[float, float] = (1.0, 1.0),
                        size: tuple[int, int] | None = None) -> torch.Tensor:
    """A random box per row (:func:`random_crop_boxes`), resized to ``size`` (default: the input's)."""
    _check_batch(images)
    boxes = random_crop_boxes(images.shape[0], images.shape[2], images.shape[3], generator, scale, ratio)
    return resized_crop(images, boxes, size)


def blur_kernel_size(side: int, fraction: float = 0.05) -> int:
    """An odd kernel of about ``fraction`` of ``side``, at least 3: 11 at 224, 7 at 128, 3 at 32."""
    k = max(3, round(fraction * side))
    return k if k % 2 else k + 1


def gaussian_blur(images: torch.Tensor, sigma: torch.Tensor, kernel_size: int) -> torch.Tensor:
    """Separable Gaussian blur, row ``i`` with ``sigma[i]``, an odd ``kernel_size``, reflect padding.

    The kernel is ``exp(-x^2 / (2 sigma^2))`` for ``x = -k//2 .. k//2``, normalised to sum 1
    (torchvision's ``gaussian_blur``), so a constant image stays constant.
    """
    _check_batch(images)
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise ValueError(f"kernel_size must be odd and positive, got {kernel_size}")
    batch, channels, height, width = images.shape
    half = kernel_size // 2
    if half >= min(height, width):
        raise ValueError(f"kernel {kernel_size} too large for a {height}x{width} image (reflect padding)")
    x = torch.arange(kernel_size, dtype=torch.float64) - half
    sigma = torch.as_tensor(sigma, dtype=torch.float64).reshape(-1, 1)
    kernel = torch.exp(-(x**2) / (2 * sigma**2))
    kernel = (kernel / kernel.sum(dim=1, keepdim=True)).to(images.device, images.dtype)  # (B, k)
    kernel = kernel.repeat_interleave(channels, dim=0)  # (B * C, k): one filter per channel of each row
    flat = F.pad(images, (half, half, half, half), mode="reflect").reshape(1, batch * channels,
                                                                           height + 2 * half, width + 2 * half)
    flat = F.conv2d(flat, kernel.view(-1, 1, 1, kernel_size), groups=batch * channels)
    flat = F.conv2d(flat, kernel.view(-1, 1, kernel_size, 1), groups=batch * channels)
    return flat.reshape(batch, channels, height, width)


def augment(images: torch.Tensor, generator: torch.Generator | None, config: AugmentConfig = AugmentConfig()
            ) -> torch.Tensor:
    """Random resized crop back to the input size, then (if ``config.blur``) a random blur.

    ``images`` is a float ``(B, 3, H, W)`` batch in ``[0, 1]``; the result has its shape and
    stays in ``[0, 1]`` (both steps are convex combinations of input pixels). ``generator`` is
    a CPU generator (``None``: torch's global one).
    """
    _check_batch(images)
    out = random_resized_crop(images, generator, config.crop_scale, config.crop_ratio)
    if config.blur:
        sigma = _uniform(images.shape[0], *config.blur_sigma, generator)
        kernel = blur_kernel_size(min(images.shape[2], images.shape[3]), config.blur_fraction)
        out = gaussian_blur(out, sigma, kernel)
    return out
