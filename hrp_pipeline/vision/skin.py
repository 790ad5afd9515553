"""Skin segmentation by colour thresholds, as the public label-extraction code does it.

A pixel is skin when it falls in either of two boxes (docs/reference.md section 4):

* HSV (OpenCV scale: H in 0..180, S and V in 0..255): ``[0, 40, 0] .. [25, 255, 255]``;
* YCrCb (OpenCV channel order Y, Cr, Cb): ``[0, 138, 67] .. [255, 173, 133]``.

The union is cleaned with a morphological opening (erode then dilate: drops isolated noise
pixels) and a closing (dilate then erode: fills pin-holes in the hand), with elliptical kernels
whose size grows with the image. The hoi-forecast preprocessing adds a watershed/Otsu step; it
does not help on the frame sizes this pipeline uses, so it is left out.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Inclusive lower / upper bounds of the HSV skin box (OpenCV HSV scale).
HSV_LOWER = np.array([0, 40, 0], np.uint8)
HSV_UPPER = np.array([25, 255, 255], np.uint8)
#: Inclusive lower / upper bounds of the YCrCb skin box (OpenCV order Y, Cr, Cb).
YCRCB_LOWER = np.array([0, 138, 67], np.uint8)
YCRCB_UPPER = np.array([255, 173, 133], np.uint8)


def _check_rgb(rgb: np.ndarray) -> None:
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        desc = f"{rgb.dtype} array of shape {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise ValueError(f"expected a uint8 RGB image of shape (H, W, 3), got a {desc}")


def skin_color_mask(rgb: np.ndarray) -> np.ndarray:
    """Per-pixel colour test only (no clean-up): ``(H, W)`` bool, True where either box holds."""
    _check_rgb(rgb)
    rgb = np.ascontiguousarray(rgb)
    hsv = cv2.inRange(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV), HSV_LOWER, HSV_UPPER)
    ycrcb = cv2.inRange(cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb), YCRCB_LOWER, YCRCB_UPPER)
    return cv2.bitwise_or(hsv, ycrcb) > 0


def kernel_sizes(height: int, width: int) -> tuple[int, int]:
    """Odd (open, close) kernel sides for an image: 3 and 3 at 128 px, growing linearly."""
    side = min(height, width)

    def odd(x: float) -> int:
        k = max(3, int(round(x)))
        return k if k % 2 else k + 1

    return odd(side / 96), odd(side / 64)


def skin_mask(rgb: np.ndarray) -> np.ndarray:
    """Skin pixels of a uint8 RGB ``(H, W, 3)`` image as an ``(H, W)`` bool mask.

    Colour union (see the module docstring), then opening and closing with elliptical kernels
    from :func:`kernel_sizes`. Pure and fast: about 0.1 ms for a 128x128 frame.
    """
    _check_rgb(rgb)
    height, width = rgb.shape[:2]
    if height == 0 or width == 0:
        return np.zeros((height, width), bool)
    raw = skin_color_mask(rgb).view(np.uint8)
    k_open, k_close = kernel_sizes(height, width)
    open_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_open, k_open))
    close_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_close, k_close))
    cleaned = cv2.morphologyEx(raw, cv2.MORPH_OPEN, open_kernel)
    # Closing with the default constant border would erode skin that touches the image edge
    # (a forearm entering the frame): replicate the border instead.
    cleaned = cv2.morphologyEx(cleaned, cv2.MORPH_CLOSE, close_kernel, borderType=cv2.BORDER_REPLICATE)
    return cleaned.astype(bool)
