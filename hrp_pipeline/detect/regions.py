"""Flat regions: the parts of a frame bounded by colour edges, for the classical detector.

A hand with its forearm is one smooth patch of one skin tone with a clear silhouette; an object
with a rim is a compact patch with a closed boundary. Wood grain, gravel, brick and grass break
up into many small patches. So the frame is cut along its colour edges (Sobel gradient of a
slightly blurred CIE Lab image above ``edge`` delta-E units per pixel) and the 4-connected
edge-free components are the regions. Used twice:

- :func:`hand_candidates`: regions large enough, touching the frame border, mostly inside the
  fixed skin colour boxes: the seed hands from which a clip's skin colour is learned when the
  colour boxes see skin everywhere (:func:`consistent_seeds` keeps the frames whose seed has
  the clip's dominant colour);
- :func:`object_regions`: compact regions that do not touch the border: active-object
  candidates on a photo table where saturation means nothing.

What it cannot do: separate a hand from a table of its colour with no edge between them (the
hand then merges into a region too large to be a hand and is dropped), or keep a photo-textured
object in one piece (it breaks up and is not found).
"""

from __future__ import annotations

import cv2
import numpy as np

from hrp_pipeline.vision.skin_model import lab

__all__ = ["edge_free_regions", "hand_candidates", "consistent_seeds", "object_regions", "region_vote"]


def edge_free_regions(frame: np.ndarray, edge: float) -> tuple[int, np.ndarray, np.ndarray]:
    """(n, labels, stats) of the 4-connected edge-free components of an RGB frame."""
    colours = cv2.GaussianBlur(lab(frame), (0, 0), 1.0)
    g2 = np.zeros(frame.shape[:2], np.float32)
    for k in range(3):
        gx = cv2.Sobel(colours[..., k], cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(colours[..., k], cv2.CV_32F, 0, 1, ksize=3)
        g2 += gx * gx + gy * gy
    flat = (np.sqrt(g2) / 8 < edge).astype(np.uint8)  # /8: the 3x3 Sobel's gain
    return cv2.connectedComponentsWithStats(flat, connectivity=4)[:3]


def _on_border(labels: np.ndarray) -> set[int]:
    return set(np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))) - {0}


def hand_candidates(frame: np.ndarray, skin: np.ndarray, edge: float, min_area: int, max_area: int,
                    min_skin: float) -> np.ndarray | None:
    """The largest border-touching region of ``min_area`` to ``max_area`` pixels, at least
    ``min_skin`` of it in ``skin``; closed (edges inside it filled); None when there is none."""
    n, labels, stats = edge_free_regions(frame, edge)
    border = _on_border(labels)
    best, best_area = None, 0
    for j in border:
        area = stats[j, cv2.CC_STAT_AREA]
        if not min_area <= area <= max_area or area <= best_area:
            continue
        region = labels == j
        if skin[region].mean() < min_skin:
            continue
        best, best_area = region, area
    if best is None:
        return None
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    return cv2.morphologyEx(best.astype(np.uint8), cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE) > 0


def region_vote(frame: np.ndarray, mask: np.ndarray, edge: float, min_share: float = 0.5) -> np.ndarray:
    """``mask`` made whole by regions: the edge-free regions that ``mask`` covers for at least
    ``min_share``, closed; stray mask pixels in regions it mostly misses fall away."""
    n, labels, stats = edge_free_regions(frame, edge)
    covered = np.bincount(labels.ravel(), weights=mask.ravel().astype(np.float64), minlength=n)
    share = covered / np.maximum(stats[:, cv2.CC_STAT_AREA], 1)
    share[0] = 0.0  # the edges themselves
    voted = (share >= min_share)[labels]
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    return cv2.morphologyEx(voted.astype(np.uint8), cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE) > 0


def consistent_seeds(frames: np.ndarray, seeds: list[np.ndarray | None], max_delta_e: float) -> list[bool]:
    """Which seeds have the clip's dominant seed colour (median Lab within ``max_delta_e``).

    A hand keeps its tone through the clip; regions of the table picked by mistake differ from
    frame to frame, so the median over the seeds is the hand's colour when most seeds are hands.
    """
    means = np.full((len(frames), 3), np.nan)
    for t, (frame, seed) in enumerate(zip(frames, seeds)):
        if seed is not None:
            means[t] = np.median(lab(frame)[seed], axis=0)
    found = np.isfinite(means[:, 0])
    if not found.any():
        return [False] * len(frames)
    centre = np.median(means[found], axis=0)
    close = np.linalg.norm(np.nan_to_num(means - centre, nan=1e6), axis=1) <= max_delta_e
    return list(close & found)


def object_regions(frame: np.ndarray, exclude: np.ndarray, edge: float, min_area: int, max_area: int,
                   min_solidity: float) -> list[np.ndarray]:
    """Compact regions not touching the border, mostly outside ``exclude`` (hands), filled."""
    n, labels, stats = edge_free_regions(frame, edge)
    border = _on_border(labels)
    out = []
    for j in range(1, n):
        area = stats[j, cv2.CC_STAT_AREA]
        if j in border or not min_area <= area <= max_area:
            continue
        region = labels == j
        if exclude[region].mean() > 0.5:
            continue
        contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        hull = cv2.convexHull(np.concatenate(contours))
        filled = np.zeros(region.shape, np.uint8)
        cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
        hull_area = cv2.contourArea(hull)
        if hull_area <= 0 or filled.sum() / hull_area < min_solidity:
            continue
        out.append(filled > 0)
    return out
