"""Seed hands for the classical detector where the colour boxes see skin everywhere.

:func:`seed_components` finds the frames whose hand can be trusted from colour and shape alone
(colour clusters, the skin locus, one arm-like component); :class:`ClipColours` holds the clip's
clusters and also gives object candidates at a fingertip (:meth:`ClipColours.objects_near`).
Design notes (the four steps, what it cannot do): docs/design.md, section hrp_pipeline/detect/seeds.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hrp_pipeline.vision.skin_model import lab

__all__ = ["SKIN_CHROMA", "SKIN_HUE_DEG", "ClipColours", "seed_components"]

#: Hue angle (degrees) and chroma of the CIE Lab skin locus used for the seed cluster.
SKIN_HUE_DEG = (45.0, 70.0)
SKIN_CHROMA = (6.0, 35.0)
_K = 8
_L_WEIGHT = 0.5
_SAMPLE_STEP = 37  # every n-th pixel of the clip goes into k-means
_FRAME_STEP = 2
_AREA = (0.015, 0.3)
_MIN_ENTRY_Y = 0.4
_MIN_ELONGATION = 2.0
_MIN_FILL = 0.55
#: Object candidates: at most this far (px) from the fingertip, and this solid (area / hull area).
_OBJECT_REACH_PX = 4
_OBJECT_SOLIDITY = 0.8


def _arm_like(component: np.ndarray) -> bool:
    h, w = component.shape
    ys, xs = np.nonzero(component)
    on_border = (xs == 0) | (ys == 0) | (xs == w - 1) | (ys == h - 1)
    if not on_border.any() or ys[on_border].mean() < _MIN_ENTRY_Y * h:
        return False
    (_, _), (a, b), _ = cv2.minAreaRect(np.stack([xs, ys], 1).astype(np.float32))
    long, short = max(a, b), max(1.0, min(a, b))
    return long / short >= _MIN_ELONGATION and len(xs) / max(1.0, a * b) >= _MIN_FILL


def _in_skin_locus(centre_lab: np.ndarray) -> bool:
    _, a, b = (float(v) for v in centre_lab)
    hue = math.degrees(math.atan2(b, a))
    chroma = math.hypot(a, b)
    return SKIN_HUE_DEG[0] <= hue <= SKIN_HUE_DEG[1] and SKIN_CHROMA[0] <= chroma <= SKIN_CHROMA[1]


@dataclass(frozen=True)
class ClipColours:
    """A clip's colour clusters: every pixel's cluster (T, H, W) and the centres (K, 3, CIE Lab)."""

    assign: np.ndarray
    centres: np.ndarray

    @classmethod
    def of(cls, frames: np.ndarray) -> ClipColours:
        """k-means of the clip's Lab colours (docs/design.md, step 1); deterministic."""
        frames = np.asarray(frames)
        T, h, w = frames.shape[:3]
        weights = np.array([_L_WEIGHT, 1.0, 1.0], np.float32)
        colours = np.stack([lab(f) for f in frames]).reshape(-1, 3) * weights
        cv2.setRNGSeed(0)
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.5)
        _, _, centres = cv2.kmeans(np.ascontiguousarray(colours[::_SAMPLE_STEP]), _K, None, criteria, 2,
                                   cv2.KMEANS_PP_CENTERS)
        assign = np.empty(len(colours), np.int32)
        for start in range(0, len(colours), 1 << 16):  # nearest centre, in chunks (bounded memory)
            chunk = colours[start:start + (1 << 16)]
            assign[start:start + len(chunk)] = ((chunk[:, None, :] - centres[None]) ** 2).sum(-1).argmin(1)
        return cls(assign.reshape(T, h, w), centres / weights)

    def components(self, t: int, k: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(n, labels, stats) of cluster ``k``'s opened and closed mask in frame ``t``."""
        mask = cv2.morphologyEx((self.assign[t] == k).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        return cv2.connectedComponentsWithStats(mask, connectivity=8)[:3]

    def seed_components(self, min_frames: int, frame_step: int = _FRAME_STEP) -> dict[int, np.ndarray]:
        """``{frame: (H, W) bool mask of its seed hand with forearm}`` (steps 2-4); empty when none can be trusted."""
        T, h, w = self.assign.shape
        candidates: list[dict[int, np.ndarray]] = []  # per skin-hued cluster: its arm-like component per frame
        for k, centre in enumerate(self.centres):
            if not _in_skin_locus(centre):
                continue
            found: dict[int, np.ndarray] = {}
            for t in range(0, T, frame_step):
                n, labels, stats = self.components(t, k)
                arms = [labels == j for j in range(1, n)
                        if _AREA[0] <= stats[j, cv2.CC_STAT_AREA] / (h * w) <= _AREA[1] and _arm_like(labels == j)]
                if len(arms) == 1:
                    found[t] = arms[0]
            if len(found) >= min_frames:
                candidates.append(found)
        return max(candidates, key=len) if candidates else {}

    def objects_near(self, t: int, hand: np.ndarray, tip: np.ndarray, area: tuple[float, float]) -> list[np.ndarray]:
        """Object candidates at a fingertip in frame ``t``: compact cluster components beside the hand.

        Components of any cluster, outside the ``hand`` mask (with its forearm), of ``area`` (a
        share of the frame), off the frame border, solid (at least 80 % of their convex hull:
        a rounded box, a cup, not a strip of grain) and within 4 px of the fingertip ``tip``.
        """
        T, h, w = self.assign.shape
        out = []
        for k in range(len(self.centres)):
            n, labels, stats = self.components(t, k)
            for j in range(1, n):
                if not area[0] <= stats[j, cv2.CC_STAT_AREA] / (h * w) <= area[1]:
                    continue
                x, y, bw, bh = stats[j, :4]
                if x == 0 or y == 0 or x + bw >= w or y + bh >= h:
                    continue
                component = (labels == j) & ~hand
                ys, xs = np.nonzero(component)
                if len(xs) == 0 or np.min((xs - tip[0]) ** 2 + (ys - tip[1]) ** 2) > _OBJECT_REACH_PX**2:
                    continue
                contours, _ = cv2.findContours(component.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                hull = cv2.contourArea(cv2.convexHull(np.concatenate(contours)))
                if len(xs) / max(hull, 1.0) >= _OBJECT_SOLIDITY:
                    out.append(component)
        return out


def seed_components(frames: np.ndarray, min_frames: int, frame_step: int = _FRAME_STEP) -> dict[int, np.ndarray]:
    """``{frame index: (H, W) bool mask of its seed hand with forearm}``; empty when none can be trusted."""
    return ClipColours.of(frames).seed_components(min_frames, frame_step)
