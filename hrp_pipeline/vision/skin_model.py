"""Skin where the hands are: a per-clip colour model learned from the detected hand boxes.

:class:`ClipSkinModel` (``fit`` from hand boxes, ``fit_masks`` from seed pixels, ``mask``) is a Gaussian in
Lab whose threshold lets at most :data:`MAX_BACKGROUND_SHARE` of the clip's background pass;
:func:`hand_connected_skin` keeps the skin connected to a hand box.
Design notes (the samples, the threshold, ambiguity, what it cannot do): docs/design.md,
section hrp_pipeline/vision/skin_model.py.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from hrp_pipeline.vision.skin import _check_rgb, kernel_sizes, skin_mask

__all__ = ["MAX_BACKGROUND_SHARE", "MAX_STRAY_SKIN", "ClipSkinModel", "boxes_isolate_skin", "hand_connected_skin",
           "lab", "stray_skin_share", "valid_boxes"]

#: At most this share of the background samples may be called skin (threshold calibration).
MAX_BACKGROUND_SHARE = 0.05
#: 99% point of chi-square with 3 degrees of freedom: the widest skin threshold.
CHI2_3_99 = 11.345
#: Central part of a hand box used for skin samples (fraction of its width and height).
_CORE = 0.5
#: Trimming: samples beyond this d2 (chi-square 3 dof, 97.5%) are dropped before re-fitting.
_TRIM_D2 = 9.35
_TRIM_ITERATIONS = 4
#: Fewer skin samples than this: no model (the caller falls back).
MIN_SKIN_SAMPLES = 30
#: Samples kept per side (subsampled evenly beyond it), to bound the cost on long clips.
_MAX_SAMPLES = 40_000
#: Covariance floor (Lab units squared) so that a flat-coloured hand does not give a zero-width model.
_MIN_VAR = 4.0


def lab(rgb: np.ndarray) -> np.ndarray:
    """float32 CIE Lab (L 0..100, a and b about -128..127) of a uint8 RGB image (..., 3).

    Converted as one row of pixels: about 4x faster on a 128x128 frame than one pixel per row,
    and the same to the bit for every one of the 2^24 colours (checked exhaustively; the
    conversion is per pixel).
    """
    rgb = np.asarray(rgb)
    flat = rgb.reshape(1, -1, 3).astype(np.float32) * np.float32(1.0 / 255.0)
    return cv2.cvtColor(flat, cv2.COLOR_RGB2Lab).reshape(rgb.shape[:-1] + (3,))


def valid_boxes(boxes) -> np.ndarray:
    """(n, 4) float64 of the finite, well-ordered (``x1 <= x2``, ``y1 <= y2``) boxes in a sequence of boxes."""
    boxes = np.asarray([list(b) for b in boxes], np.float64).reshape(-1, 4)
    ok = np.isfinite(boxes).all(axis=1) & (boxes[:, 2] >= boxes[:, 0]) & (boxes[:, 3] >= boxes[:, 1])
    return boxes[ok]


def _box_slices(box: np.ndarray, hw: tuple[int, int], grow: float = 0.0,
                shrink: float = 1.0) -> tuple[slice, slice] | None:
    """Rows, columns of ``box`` scaled about its centre by ``shrink`` then grown by ``grow`` x its size."""
    h, w = hw
    x1, y1, x2, y2 = box
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    half_w = (x2 - x1 + 1) * (shrink / 2 + grow)
    half_h = (y2 - y1 + 1) * (shrink / 2 + grow)
    c1, c2 = max(0, int(np.floor(cx - half_w + 0.5))), min(w, int(np.ceil(cx + half_w + 0.5)))
    r1, r2 = max(0, int(np.floor(cy - half_h + 0.5))), min(h, int(np.ceil(cy + half_h + 0.5)))
    if c2 <= c1 or r2 <= r1:
        return None
    return slice(r1, r2), slice(c1, c2)


def _even_subsample(x: np.ndarray, limit: int) -> np.ndarray:
    if len(x) <= limit:
        return x
    return x[np.linspace(0, len(x) - 1, limit).astype(np.int64)]


def _d2(x: np.ndarray, mean: np.ndarray, inv_cov: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances of ``x`` (..., 3) to ``mean``: ``sum_ij d_i A_ij d_j``.

    Summed term by term, ``i`` outer and ``j`` inner, each term ``(d_i * A_ij) * d_j`` in the
    dtype of ``x``: the order ``np.einsum("...i,ij,...j->...")`` uses, so the result is the same
    to the bit (tests/vision/test_skin_model.py), at about a quarter of the time (on 128x128
    frames, 0.17 against 0.65 ms).
    """
    diff = np.asarray(x - mean)
    dtype = np.result_type(diff, inv_cov)  # einsum's: float32 only when all three are
    diff = np.ascontiguousarray(np.moveaxis(diff, -1, 0), dtype=dtype)  # (3, ...), each coordinate contiguous
    total = np.zeros(diff.shape[1:], dtype)
    term = np.empty_like(total)
    for i in range(3):
        for j in range(3):
            np.multiply(diff[i], inv_cov[i, j], out=term)
            term *= diff[j]
            total += term
    return total


def _gaussian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = x.mean(axis=0)
    cov = np.cov(x, rowvar=False) + np.eye(3) * _MIN_VAR
    return mean, np.linalg.inv(cov)


@dataclass(frozen=True)
class ClipSkinModel:
    """A clip's skin colour (Gaussian in Lab) and its background-calibrated threshold."""

    mean: np.ndarray  # (3,) Lab
    inv_cov: np.ndarray  # (3, 3)
    threshold: float  # on the squared Mahalanobis distance
    ambiguity: float  # share of background samples within the chi-square threshold (0 clean .. 1)
    n_skin_samples: int
    n_background_samples: int

    @classmethod
    def fit(cls, frames: np.ndarray | Sequence[np.ndarray], hand_boxes: Sequence[np.ndarray],
            max_background_share: float = MAX_BACKGROUND_SHARE) -> ClipSkinModel | None:
        """Learn the model from ``frames`` (T, H, W, 3) uint8 RGB and per-frame hand boxes.

        ``hand_boxes[t]`` is an (n_t, 4) array of the boxes detected in frame ``t`` (may be
        empty). None when the boxes hold fewer than :data:`MIN_SKIN_SAMPLES` pixels.
        """
        if len(hand_boxes) != len(frames):
            raise ValueError(f"{len(frames)} frames but {len(hand_boxes)} hand-box lists")
        skin, background = [], []
        for frame, boxes in zip(frames, hand_boxes):
            boxes = valid_boxes(boxes)
            if len(boxes) == 0:
                continue
            _check_rgb(frame)
            hw = frame.shape[:2]
            near = np.zeros(hw, bool)
            colours = None
            for box in boxes:
                core = _box_slices(box, hw, shrink=_CORE)
                grown = _box_slices(box, hw, grow=1.0)
                if core is None or grown is None:
                    continue
                colours = lab(frame) if colours is None else colours
                skin.append(colours[core].reshape(-1, 3))
                near[grown] = True
            if colours is not None:
                background.append(colours[~near][::3])
        return cls._from_samples(skin, background, max_background_share)

    @classmethod
    def fit_masks(cls, frames: np.ndarray | Sequence[np.ndarray], masks: dict[int, np.ndarray],
                  max_background_share: float = MAX_BACKGROUND_SHARE) -> ClipSkinModel | None:
        """Learn the model from seed pixels: ``masks[t]`` (H, W) bool, pixels known to be skin in frame ``t``.

        The background samples are the pixels of those frames away from the seeds (outside the
        seed mask dilated by a tenth of the frame side). None with too few seed pixels.
        """
        skin, background = [], []
        for t, mask in masks.items():
            _check_rgb(frames[t])
            colours = lab(frames[t])
            skin.append(colours[mask])
            k = max(3, (min(mask.shape) // 10) | 1)
            near = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
            background.append(colours[~near][::3])
        return cls._from_samples(skin, background, max_background_share)

    @classmethod
    def _from_samples(cls, skin: list[np.ndarray], background: list[np.ndarray],
                      max_background_share: float) -> ClipSkinModel | None:
        """The trimmed skin Gaussian and its background-calibrated threshold (docs/design.md)."""
        if not skin:
            return None
        x = _even_subsample(np.concatenate(skin).astype(np.float64), _MAX_SAMPLES)
        if len(x) < MIN_SKIN_SAMPLES:
            return None
        # Trimmed Gaussian: start from the median and a robust spread, then refit on the inliers.
        mean = np.median(x, axis=0)
        mad = np.median(np.abs(x - mean), axis=0) * 1.4826
        inv_cov = np.diag(1.0 / np.maximum(mad**2, _MIN_VAR))
        for _ in range(_TRIM_ITERATIONS):
            keep = _d2(x, mean, inv_cov) <= _TRIM_D2
            if keep.sum() < MIN_SKIN_SAMPLES:
                break
            mean, inv_cov = _gaussian(x[keep])
        bg = _even_subsample(np.concatenate(background).astype(np.float64), _MAX_SAMPLES) if background else None
        threshold, ambiguity = CHI2_3_99, 0.0
        if bg is not None and len(bg):
            d2 = _d2(bg, mean, inv_cov)
            ambiguity = float(np.mean(d2 < CHI2_3_99))
            threshold = float(min(CHI2_3_99, np.quantile(d2, max_background_share)))
        return cls(mean, inv_cov, threshold, ambiguity, len(x), 0 if bg is None else len(bg))

    def distance2(self, frame: np.ndarray) -> np.ndarray:
        """(H, W) float32 squared Mahalanobis distance of each pixel's colour to the skin model."""
        _check_rgb(frame)
        return _d2(lab(frame), self.mean.astype(np.float32), self.inv_cov.astype(np.float32))

    def mask(self, frame: np.ndarray) -> np.ndarray:
        """(H, W) bool skin mask of one frame: the colour test, then opening and closing."""
        raw = (self.distance2(frame) < self.threshold).astype(np.uint8)
        k_open, k_close = kernel_sizes(*raw.shape)
        raw = cv2.morphologyEx(raw, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_open,) * 2))
        raw = cv2.morphologyEx(raw, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_close,) * 2),
                               borderType=cv2.BORDER_REPLICATE)
        return raw.astype(bool)


def hand_connected_skin(skin: np.ndarray, hand_boxes, max_share: float) -> np.ndarray | None:
    """Skin pixels connected to a hand box (hand and forearm), or None when they are implausible.

    ``skin`` (H, W) bool; ``hand_boxes`` (n, 4). The result keeps the connected components of
    ``skin`` that meet a hand box, limited to within twice the box's size of it (a forearm, not
    a skin-coloured counter that touches it). None when that still covers more than
    ``max_share`` of the frame: the caller must not trust it (and should count it).
    """
    boxes = valid_boxes(hand_boxes)
    hw = skin.shape
    out = np.zeros(hw, bool)
    if len(boxes) == 0 or not skin.any():
        return out
    n, labels = cv2.connectedComponents(skin.astype(np.uint8), connectivity=8)
    reach = np.zeros(hw, bool)
    touching: set[int] = set()
    for box in boxes:
        inside = _box_slices(box, hw)
        grown = _box_slices(box, hw, grow=2.0)
        if inside is None or grown is None:
            continue
        touching.update(int(v) for v in np.unique(labels[inside]) if v)
        reach[grown] = True
    if touching:
        out = np.isin(labels, sorted(touching)) & reach
    if out.mean() > max_share:
        return None
    return out


#: Median share of skin-box pixels away from the hands up to which the colour boxes are trusted.
MAX_STRAY_SKIN = 0.02


def stray_skin_share(skin: np.ndarray, hand_boxes, max_hand_share: float = 0.25) -> float:
    """Share of a frame's pixels that ``skin`` calls skin away from the hands.

    The hands' own skin is what :func:`hand_connected_skin` connects to ``hand_boxes`` (hand and
    forearm, at most ``max_hand_share`` of the frame); when that is implausible (a table of skin
    colour touching the hand) every skin pixel counts as stray.
    """
    hands = hand_connected_skin(skin, hand_boxes, max_hand_share)
    stray = skin if hands is None else skin & ~hands
    return float(stray.mean())


def boxes_isolate_skin(frames: np.ndarray | Sequence[np.ndarray], hand_boxes: Sequence[np.ndarray],
                       max_frames: int = 16) -> bool:
    """Whether the fixed colour boxes see skin only at the hands in this clip.

    The median :func:`stray_skin_share` of the fixed-box mask over up to ``max_frames`` frames
    with hand boxes is at most :data:`MAX_STRAY_SKIN`: the table is not skin-coloured, and the
    boxes' own mask (which keeps the shaded outline of the hand that a trimmed Gaussian drops)
    can be used as it is.
    """
    with_boxes = [t for t, boxes in enumerate(hand_boxes) if len(valid_boxes(boxes))]
    if not with_boxes:
        return False
    picks = [with_boxes[i] for i in np.linspace(0, len(with_boxes) - 1, min(max_frames, len(with_boxes))).astype(int)]
    shares = [stray_skin_share(skin_mask(frames[t]), hand_boxes[t]) for t in picks]
    return float(np.median(shares)) <= MAX_STRAY_SKIN
