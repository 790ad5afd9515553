"""Contact points at the contact frame, and the contact label: GMM means in a canonical order.

Following the public label-extraction code (docs/reference.md section 4): the contact points are the
skin pixels on the hand's exterior (the outline of the largest skin region in the hand box) that
lie inside the hand box ∩ active-object box; when the outline gives too few, every skin pixel
in the intersection is used instead.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from hrp_pipeline.vision.skin import skin_mask


def _int_box(box, hw: tuple[int, int]) -> tuple[int, int, int, int] | None:
    h, w = hw
    x1, y1, x2, y2 = (float(v) for v in box)
    x1, y1 = max(0, int(np.floor(x1))), max(0, int(np.floor(y1)))
    x2, y2 = min(w - 1, int(np.ceil(x2))), min(h - 1, int(np.ceil(y2)))
    return (x1, y1, x2, y2) if x2 >= x1 and y2 >= y1 else None


def contact_points(frame: np.ndarray, hand_box, object_box, min_points: int = 10,
                   skin: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) float64 pixel (x, y) of hand-exterior skin pixels inside hand box ∩ object box."""
    hw = frame.shape[:2]
    hand = _int_box(hand_box, hw)
    inter = _int_box((max(hand_box[0], object_box[0]), max(hand_box[1], object_box[1]),
                      min(hand_box[2], object_box[2]), min(hand_box[3], object_box[3])), hw)
    if hand is None or inter is None:
        return np.empty((0, 2))
    skin = skin_mask(frame) if skin is None else skin
    hx1, hy1, hx2, hy2 = hand
    region = skin[hy1 : hy2 + 1, hx1 : hx2 + 1].astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(region, connectivity=8)
    if n <= 1:
        return np.empty((0, 2))
    largest = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    contours, _ = cv2.findContours(largest, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outline = np.concatenate([c.reshape(-1, 2) for c in contours]) + [hx1, hy1]
    ix1, iy1, ix2, iy2 = inter
    inside = (outline[:, 0] >= ix1) & (outline[:, 0] <= ix2) & (outline[:, 1] >= iy1) & (outline[:, 1] <= iy2)
    points = np.unique(outline[inside], axis=0)
    if len(points) < min_points:  # fall back to every skin pixel of the intersection
        ys, xs = np.nonzero(skin[iy1 : iy2 + 1, ix1 : ix2 + 1])
        points = np.stack([xs + ix1, ys + iy1], axis=1)
    return points.astype(np.float64)


def canonical_order(means: np.ndarray) -> np.ndarray:
    """Means sorted by x, then y: a fixed order, so that the label is a function of the points."""
    means = np.asarray(means, dtype=np.float64)
    return means[np.lexsort((means[:, 1], means[:, 0]))]


def contact_means(points: np.ndarray, modes: int = 5, seed: int = 0) -> np.ndarray | None:
    """The ``modes`` GMM means of ``points`` (N, 2) in canonical order, or None if too few points.

    Needs at least ``modes`` distinct points. Fitting is deterministic for a given ``seed``.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0 or len(np.unique(points, axis=0)) < modes:
        return None
    gmm = GaussianMixture(n_components=modes, covariance_type="full", reg_covar=1e-3,
                          random_state=seed, max_iter=100)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gmm.fit(points)
    return canonical_order(gmm.means_)
