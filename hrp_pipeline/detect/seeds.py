"""Seed hands for the classical detector where the colour boxes see skin everywhere.

On wood, cardboard, skin-toned or warm-lit tables the fixed skin colour boxes accept most of the
frame, so no plausible hand comes out of them and no clip skin model can be learned. This
module finds a few frames whose hand it can trust from colour and shape alone:

1. **Colour clusters**: k-means (``k = 8``, OpenCV, seeded) of the clip's CIE Lab colours (L
   weighted by 1/2, so that shading splits a hand less than hue does), on a subsample of every
   frame; every pixel takes its nearest centre.
2. **Arm-like components**: per cluster and per sampled frame (every second one), the
   components of its opened and closed mask that look like a forearm with its hand: 1.5 - 30 %
   of the frame, touching the frame border in the lower 60 % of the frame (egocentric video:
   arms come in from below), elongated (the sides of the minimum-area rectangle at least 2:1)
   and strip-like (at least 55 % of that rectangle filled). Wood grain, gravel and photo
   texture make clusters of scattered, irregular pieces; a hand is one uniform strip.
3. **Skin locus**: only clusters whose centre lies where human skin lies in CIE Lab, from very
   light to very dark: hue angle ``atan2(b*, a*)`` 45 - 70 degrees and chroma 6 - 35 (skin
   varies mostly in L* and b*, little in hue). Bright red, orange, yellow and green surfaces
   fall outside; brown wood and beige card can fall inside, which step 2 must then reject.
4. **The seed cluster** is the candidate with the most frames holding exactly one
   arm-like component (at least ``min_frames``); its components in those frames are the seeds.

What it cannot do: tell a hand from a strip-shaped surface of a skin hue entering from below
(a wooden board's edge), or find a hand whose colour the clustering merges with the table's
(the same hue and brightness): then it returns no seeds and the detector says it cannot tell.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from hrp_pipeline.vision.skin_model import lab

__all__ = ["SKIN_CHROMA", "SKIN_HUE_DEG", "seed_components"]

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


def seed_components(frames: np.ndarray, min_frames: int, frame_step: int = _FRAME_STEP) -> dict[int, np.ndarray]:
    """``{frame index: (H, W) bool mask of its seed hand with forearm}``; empty when none can be trusted."""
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
    assign = assign.reshape(T, h, w)
    opening, closing = np.ones((3, 3), np.uint8), np.ones((5, 5), np.uint8)
    candidates: list[dict[int, np.ndarray]] = []  # per skin-hued cluster: its arm-like component per frame
    for k, centre in enumerate(centres):
        if not _in_skin_locus(centre / weights):
            continue
        found: dict[int, np.ndarray] = {}
        for t in range(0, T, frame_step):
            mask = cv2.morphologyEx((assign[t] == k).astype(np.uint8), cv2.MORPH_OPEN, opening)
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, closing)
            n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            arms = [labels == j for j in range(1, n)
                    if _AREA[0] <= stats[j, cv2.CC_STAT_AREA] / (h * w) <= _AREA[1] and _arm_like(labels == j)]
            if len(arms) == 1:
                found[t] = arms[0]
        if len(found) >= min_frames:
            candidates.append(found)
    if not candidates:
        return {}
    return max(candidates, key=len)
