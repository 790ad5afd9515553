"""Frame-to-frame homographies of a clip (egocentric camera motion), from SIFT + RANSAC.

The labels of frame ``t`` are built from other frames of the same clip: contact points found
at the contact frame ``j`` are projected into ``t`` with ``H_{j->t}``, the wrist at ``t + k``
is projected back with ``H_{t+k->t}``, and the active-object box at ``j`` is projected into
``t`` (paper, section 3 and appendix "Data Pipeline"; docs/reference.md section 4). Here:

1. :func:`background_mask` blanks the hands and active objects (they move on their own and
   would pull the fit away from the camera motion), grown by a margin because a SIFT
   descriptor sees a patch around its keypoint;
2. :func:`sift_features` finds grayscale SIFT keypoints outside the mask, once per frame
   (OpenCV's contrast threshold, 0.04; a pair left without a homography tries again with a
   lower one, ``low_texture_contrast``, below);
3. :func:`estimate_homography` matches two frames (k=2 nearest neighbours, Lowe's ratio test)
   and fits a homography with RANSAC; a fit with too few matches or inliers, or a degenerate
   one (:func:`is_plausible`, or inliers that all lie on one line), is *rejected* (``H=None``),
   never replaced by a silent identity as some public code does;
4. :class:`HomographyChain` composes the consecutive-frame homographies to reach any other
   frame of the clip, up to ``max_chain`` frames away. A rejected link splits the clip into
   segments; nothing is composed across it.

Conventions: pixel coordinates ``(x, y)`` = (column, row) with pixel centres at integers, as
everywhere in the project; boxes are ``(x1, y1, x2, y2)``. A homography ``H_{a->b}`` is a
3x3 float64 array acting on column vectors ``(x, y, 1)`` of frame ``a`` and giving those of
frame ``b``; it is defined up to scale and is returned normalised to ``H[2, 2] = 1``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from hrp_pipeline.config import FINITE_POSITIVE, at_least, section, within
from hrp_pipeline.extract.projection import _check_h, _normalised, is_plausible

__all__ = [
    "CHAIN_SELF_INLIERS", "Features", "HomographyChain", "HomographyConfig", "PairEstimate",
    "background_mask", "estimate_homography", "sift_features",
]

#: Inlier count that :meth:`HomographyChain.between` reports for a frame with itself (no link
#: is used, so nothing limits the quality); the largest int32, so it fits any integer column.
CHAIN_SELF_INLIERS = 2**31 - 1

#: RANSAC inliers whose spread across their principal direction (standard deviation, in
#: pixels, in either frame) is below this lie on one line: the fit is then undetermined.
_MIN_INLIER_SPREAD_PX = 2.0
#: OpenCV's default SIFT contrast threshold, the first try of every frame pair.
SIFT_CONTRAST = 0.04
#: RANSAC iterations and confidence for :func:`cv2.findHomography`.
_RANSAC_MAX_ITERS = 2000
_RANSAC_CONFIDENCE = 0.995


@section
class HomographyConfig:
    """How homographies are estimated and chained (``params.yaml``: ``extract.homography``)."""

    ratio: Annotated[float, within(0, 1, high_open=True)] = 0.7  # Lowe ratio test: keep a match when d1 < ratio * d2
    ransac_px: Annotated[float, FINITE_POSITIVE] = 4.0  # RANSAC reprojection threshold, pixels
    min_inliers: Annotated[int, at_least(4)] = 15  # fewer matches or inliers -> no homography (never a silent identity)
    max_features: Annotated[int, at_least(0)] = 0  # cv2.SIFT_create nfeatures (0 = all)
    mask_margin_px: Annotated[int, at_least(0)] = 4  # how far around masked boxes features are also dropped
    max_chain: Annotated[int, at_least(1)] = 60  # longest chain of consecutive homographies composed
    #: SIFT contrast threshold of the last try of a frame pair the standard one (0.04) leaves
    #: without a homography (0: no such try). On a plain or codec-flattened table (MetaWorld's
    #: wood at 128 px) 0.04 finds too few keypoints; measured on 10 sim_play clips, 280 of 630
    #: pairs failed at 0.04 and 6 at 0.01, with a lower error against the true camera motion
    #: (median 0.55 against 0.70 px). Pairs that succeed at 0.04 are left as they are.
    low_texture_contrast: Annotated[float, within(0, SIFT_CONTRAST, low_open=False, high_open=True)] = 0.01


@dataclass(frozen=True)
class Features:
    """SIFT keypoints of one frame and their descriptors."""

    points: np.ndarray  # (N, 2) float32 keypoint (x, y)
    descriptors: np.ndarray  # (N, 128) float32
    #: (height, width) of the frame the features come from; :func:`estimate_homography` checks
    #: the fit's plausibility on this frame. None (features built by hand): the bounding box of
    #: the points stands in for the frame.
    frame_hw: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=np.float32).reshape(-1, 2)
        descriptors = np.asarray(self.descriptors, dtype=np.float32).reshape(-1, 128)
        if len(points) != len(descriptors):
            raise ValueError(f"{len(points)} points but {len(descriptors)} descriptors")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "descriptors", descriptors)
        if self.frame_hw is not None:
            object.__setattr__(self, "frame_hw", (int(self.frame_hw[0]), int(self.frame_hw[1])))

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class PairEstimate:
    """The homography from frame ``a`` to frame ``b`` and how well it is supported."""

    H: np.ndarray | None  # 3x3 float64 mapping pixels of frame a to frame b, None when rejected
    n_matches: int  # after the ratio test
    n_inliers: int  # RANSAC inliers (0 when rejected before RANSAC)


# --------------------------------------------------------------------------------------------
# Features and matching


def background_mask(frame_hw: tuple[int, int], boxes: np.ndarray | Sequence[Sequence[float]],
                    margin_px: int) -> np.ndarray:
    """uint8 (H, W) mask, 255 where features may be used, 0 inside ``boxes`` grown by ``margin_px``.

    ``boxes`` (M, 4) ``x1, y1, x2, y2`` in pixels (hands, active objects; may be empty). A pixel
    is blanked when its centre lies within ``margin_px`` of a box, rounded outwards. Boxes must
    be finite with ``x1 <= x2`` and ``y1 <= y2``; pass no box rather than a NaN one.
    """
    height, width = int(frame_hw[0]), int(frame_hw[1])
    if height < 1 or width < 1:
        raise ValueError(f"frame_hw must be positive, got {frame_hw!r}")
    if margin_px < 0:
        raise ValueError(f"margin_px must be >= 0, got {margin_px!r}")
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if not np.all(np.isfinite(boxes)):
        raise ValueError("boxes must be finite (leave a missing box out instead of passing NaN)")
    if np.any(boxes[:, 2] < boxes[:, 0]) or np.any(boxes[:, 3] < boxes[:, 1]):
        raise ValueError("boxes must have x1 <= x2 and y1 <= y2")
    mask = np.full((height, width), 255, dtype=np.uint8)
    for x1, y1, x2, y2 in boxes:
        c1, r1 = max(0, math.floor(x1 - margin_px)), max(0, math.floor(y1 - margin_px))
        c2, r2 = min(width - 1, math.ceil(x2 + margin_px)), min(height - 1, math.ceil(y2 + margin_px))
        if c1 <= c2 and r1 <= r2:
            mask[r1:r2 + 1, c1:c2 + 1] = 0
    return mask


def _empty_features(frame_hw: tuple[int, int]) -> Features:
    return Features(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32), frame_hw)


def sift_features(frame_rgb: np.ndarray, mask: np.ndarray | None = None,
                  config: HomographyConfig = HomographyConfig(), contrast: float = SIFT_CONTRAST) -> Features:
    """Grayscale SIFT keypoints and descriptors of an RGB frame, outside ``mask`` (0 = unused),
    at SIFT contrast threshold ``contrast`` (lower: more, fainter keypoints).

    A blank or textureless frame gives 0 features, not an exception.
    """
    frame = np.asarray(frame_rgb)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"frame_rgb must have shape (H, W, 3), got {frame.shape}")
    frame_hw = (int(frame.shape[0]), int(frame.shape[1]))
    if frame.dtype != np.uint8:
        raise ValueError(f"frame_rgb must be uint8, got {frame.dtype}")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != frame_hw:
            raise ValueError(f"mask shape {mask.shape} does not match the frame's {frame_hw}")
        mask = mask.astype(np.uint8, copy=False)
    gray = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)
    sift = cv2.SIFT_create(nfeatures=config.max_features, contrastThreshold=contrast)
    keypoints, descriptors = sift.detectAndCompute(gray, mask)
    if not keypoints or descriptors is None:
        return _empty_features(frame_hw)
    points = cv2.KeyPoint_convert(keypoints).astype(np.float32, copy=False)
    return Features(points, descriptors.astype(np.float32, copy=False), frame_hw)


def _ratio_matches(a: Features, b: Features, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``a`` and ``b`` of the matches that pass Lowe's ratio test.

    Each descriptor of ``a`` meets its nearest and second-nearest neighbour in ``b`` by L2
    distance, as ``cv2.BFMatcher(cv2.NORM_L2).knnMatch(k=2)`` finds them, from one matrix
    product: squared distances ``|x|^2 + |y|^2 - 2 x.y`` in float64, then, as OpenCV does, the
    square root in float32. SIFT's descriptors are whole numbers from 0 to 255, so every term is
    an integer far below 2^53 and the product is exact: the same matches pass as with OpenCV's
    matcher (a test checks it on real frames), at about a third of its time, which loops in
    Python over one object per match. Hand-built :class:`Features` with fractional descriptors
    are matched exactly to float64 rounding. A match passes when ``d1 < ratio * d2``; a tie for the
    nearest (``d1 == d2``) never passes, so which of the tied is "nearest" does not matter.
    """
    if len(a) == 0 or len(b) < 2:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    x, y = a.descriptors.astype(np.float64), b.descriptors.astype(np.float64)
    squared = x @ y.T
    squared *= -2.0
    squared += np.einsum("ij,ij->i", x, x)[:, None]
    squared += np.einsum("ij,ij->i", y, y)[None, :]
    rows = np.arange(len(x))
    nearest = squared.argmin(axis=1)
    first = squared[rows, nearest]
    squared[rows, nearest] = np.inf
    second = squared.min(axis=1)
    distance = lambda d2: np.sqrt(np.maximum(d2, 0.0).astype(np.float32)).astype(np.float64)  # noqa: E731
    keep = distance(first) < ratio * distance(second)
    return np.flatnonzero(keep).astype(np.intp), nearest[keep].astype(np.intp)


def _min_spread(points: np.ndarray) -> float:
    """Standard deviation of ``points`` (N, 2) across their principal direction, in pixels."""
    centred = points - points.mean(axis=0)
    return float(np.linalg.svd(centred, compute_uv=False)[-1] / math.sqrt(len(points)))


def _stand_in_frame(features: Features) -> tuple[int, int]:
    """``frame_hw`` of ``features``, or the extent of their points when it is unknown."""
    if features.frame_hw is not None:
        return features.frame_hw
    hi = np.ceil(features.points.max(axis=0)) + 1 if len(features) else np.ones(2)
    return int(hi[1]), int(hi[0])


def estimate_homography(a: Features, b: Features, config: HomographyConfig = HomographyConfig()) -> PairEstimate:
    """The homography mapping pixels of frame ``a`` to frame ``b``, or ``H=None`` when rejected.

    kNN (k=2) L2 matching, Lowe's ratio test, then :func:`cv2.findHomography` with RANSAC.
    Rejected when fewer than ``min_inliers`` matches survive the ratio test (``n_inliers=0``),
    when RANSAC finds no model or fewer than ``min_inliers`` inliers, when the inliers lie on
    one line (spread below 2 px across it, in either frame), or when the fit is implausible on
    frame ``a`` (:func:`is_plausible`).
    """
    ia, ib = _ratio_matches(a, b, config.ratio)
    n_matches = len(ia)
    if n_matches < config.min_inliers:
        return PairEstimate(None, n_matches, 0)
    src = a.points[ia].astype(np.float64)
    dst = b.points[ib].astype(np.float64)
    H, inlier_mask = cv2.findHomography(src, dst, cv2.RANSAC, config.ransac_px,
                                        maxIters=_RANSAC_MAX_ITERS, confidence=_RANSAC_CONFIDENCE)
    if H is None or inlier_mask is None:
        return PairEstimate(None, n_matches, 0)
    inliers = inlier_mask.ravel().astype(bool)
    n_inliers = int(inliers.sum())
    if n_inliers < config.min_inliers:
        return PairEstimate(None, n_matches, n_inliers)
    if min(_min_spread(src[inliers]), _min_spread(dst[inliers])) < _MIN_INLIER_SPREAD_PX:
        return PairEstimate(None, n_matches, n_inliers)
    if not is_plausible(H, _stand_in_frame(a)):
        return PairEstimate(None, n_matches, n_inliers)
    return PairEstimate(_normalised(H), n_matches, n_inliers)


# --------------------------------------------------------------------------------------------
# Chaining


def _mask_of(masks: Sequence[np.ndarray | None] | None, t: int) -> np.ndarray | None:
    return None if masks is None else masks[t]


def _timed_features(frame: np.ndarray, mask: np.ndarray | None, config: HomographyConfig, contrast: float,
                    seconds: list[float]) -> Features:
    start = time.perf_counter()
    features = sift_features(frame, mask, config, contrast)
    seconds[0] += time.perf_counter() - start
    return features


def _retry_failed(pairs: list[PairEstimate], frames: np.ndarray | Sequence[np.ndarray],
                  masks: Sequence[np.ndarray | None] | None, config: HomographyConfig, contrast: float,
                  seconds: list[float]) -> None:
    """Match again, with features outside ``masks`` at SIFT ``contrast``, the pairs without a
    homography (``pairs[t]`` maps frame t to t + 1); replace those that now find one, in place.
    Each frame's features are computed once, and only for frames next to a failed pair; the time
    SIFT takes is added to ``seconds[0]``."""
    features: dict[int, Features] = {}

    def of(t: int) -> Features:
        if t not in features:
            features[t] = _timed_features(frames[t], _mask_of(masks, t), config, contrast, seconds)
        return features[t]

    for t, pair in enumerate(pairs):
        if pair.H is None:
            retried = estimate_homography(of(t), of(t + 1), config)
            if retried.H is not None:
                pairs[t] = retried


class HomographyChain:
    """Homographies between any two frames of a clip, by composing consecutive frame pairs.

    ``pairs[t]`` maps frame ``t`` to ``t + 1``. A rejected link (``H is None``) splits the
    clip into connected segments; :meth:`between` never composes across one, nor more than
    ``max_chain`` links.

    Composition is precomputed once, so :meth:`between` costs a few 3x3 products. Within a
    segment, frames are grouped in blocks of ``max_chain`` frames from the segment's start;
    the chain keeps ``L_t = H_{anchor(t) -> t}`` from each frame's block anchor and
    ``A_k = H_{anchor_k -> anchor_{k+1}}`` between consecutive anchors. Any two frames at most
    ``max_chain`` apart lie in the same or adjacent blocks, so ``H_{a->b}`` is ``L_b inv(L_a)``
    or ``L_b A_k inv(L_a)``: every factor spans at most ``max_chain`` links. This is
    ``G_b inv(G_a)`` with ``G_t = H_{0->t}``, but its conditioning does not grow with the
    length of the clip. Every product is normalised to ``H[2, 2] = 1``, in float64.
    """

    def __init__(self, pairs: Sequence[PairEstimate], max_chain: int = HomographyConfig.max_chain) -> None:
        if isinstance(max_chain, bool) or not isinstance(max_chain, (int, np.integer)) or max_chain < 1:
            raise ValueError(f"max_chain must be an integer >= 1, got {max_chain!r}")
        self.max_chain = int(max_chain)
        self.pairs: tuple[PairEstimate, ...] = tuple(pairs)
        #: Seconds :meth:`from_frames` spent in SIFT itself (features and descriptors, every try).
        self.sift_seconds = 0.0
        self.n_frames: int = len(self.pairs) + 1
        links: list[np.ndarray | None] = []
        for t, pair in enumerate(self.pairs):
            if pair.H is None:
                links.append(None)
                continue
            H = _check_h(pair.H)
            if not (np.all(np.isfinite(H)) and H[2, 2] != 0 and np.linalg.det(H) != 0):
                raise ValueError(f"pairs[{t}].H must be finite and invertible with H[2, 2] != 0")
            links.append(_normalised(H))
        n = self.n_frames
        #: Per frame: its segment's first frame, its block anchor, and L_t = H_{anchor -> t}.
        self._segment_start = np.zeros(n, dtype=np.int64)
        self._anchor = np.zeros(n, dtype=np.int64)
        self._local = np.tile(np.eye(3), (n, 1, 1))
        #: Per frame that is an anchor: A = H_{anchor -> next anchor} (NaN when there is none).
        self._to_next_anchor = np.full((n, 3, 3), np.nan)
        #: Per link: inliers, 0 for a missing link (the minimum along a chain is then 0).
        self._inliers = np.array([p.n_inliers if p.H is not None else 0 for p in self.pairs], dtype=np.int64)
        start = anchor = 0
        for t in range(1, n):
            link = links[t - 1]
            if link is None:
                start = anchor = t
            elif t - anchor == self.max_chain:
                self._to_next_anchor[anchor] = _normalised(link @ self._local[t - 1])
                anchor = t
            else:
                self._local[t] = _normalised(link @ self._local[t - 1])
            self._segment_start[t] = start
            self._anchor[t] = anchor
        self._local_inv = np.stack([_normalised(np.linalg.inv(L)) for L in self._local]) if n else self._local

    @classmethod
    def from_frames(cls, frames: np.ndarray | Sequence[np.ndarray],
                    masks: Sequence[np.ndarray | None] | None = None,
                    config: HomographyConfig = HomographyConfig(),
                    retry_masks: Sequence[np.ndarray | None] | None = None) -> HomographyChain:
        """Features of every frame once (outside its mask), then each consecutive pair matched.

        ``frames`` (T, H, W, 3) uint8 RGB; ``masks`` one uint8 (H, W) mask per frame (0 = not
        used; None for a frame or for all of them: the whole frame). ``retry_masks``: tighter
        masks (e.g. a smaller margin around the same boxes) for a second try of the pairs the
        first masks leave without a homography: on a low-texture table the margin around the
        hand can take most of the few features there are, and one missing link cuts every chain
        across it. A pair still without one tries once more with fainter keypoints
        (``config.low_texture_contrast``, outside the tightest masks given): a plain table gives
        too few at SIFT's standard threshold. Every try passes the same checks
        (:func:`estimate_homography`); a pair found by an earlier try is kept as it is.
        """
        for name, given in (("masks", masks), ("retry_masks", retry_masks)):
            if given is not None and len(given) != len(frames):
                raise ValueError(f"{len(frames)} frames but {len(given)} {name}")
        if len(frames) == 0:
            raise ValueError("a clip needs at least one frame")

        sift = [0.0]
        features = [_timed_features(frame, _mask_of(masks, t), config, SIFT_CONTRAST, sift)
                    for t, frame in enumerate(frames)]
        pairs = [estimate_homography(features[t], features[t + 1], config) for t in range(len(frames) - 1)]
        tightest = masks if retry_masks is None else retry_masks
        tries = [] if retry_masks is None else [(retry_masks, SIFT_CONTRAST)]
        if config.low_texture_contrast:
            tries.append((tightest, config.low_texture_contrast))
        for try_masks, contrast in tries:
            _retry_failed(pairs, frames, try_masks, config, contrast, sift)
        chain = cls(pairs, max_chain=config.max_chain)
        chain.sift_seconds = sift[0]
        return chain

    def _check_frame(self, t: int) -> int:
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or not 0 <= t < self.n_frames:
            raise IndexError(f"frame {t!r} is outside the clip's {self.n_frames} frames")
        return int(t)

    def _forward(self, a: int, b: int) -> np.ndarray:
        """H_{a->b} for a < b in one segment, at most max_chain apart."""
        anchor_a, anchor_b = self._anchor[a], self._anchor[b]
        if anchor_a == anchor_b:
            H = self._local[b] @ self._local_inv[a]
        else:  # adjacent blocks: b - a <= max_chain = block length
            H = self._local[b] @ self._to_next_anchor[anchor_a] @ self._local_inv[a]
        return _normalised(H)

    def between(self, a: int, b: int) -> tuple[np.ndarray | None, int]:
        """``H_{a->b}`` and the smallest inlier count of the links it composes.

        ``(identity, CHAIN_SELF_INLIERS)`` for ``a == b``; ``(None, 0)`` when a link between
        them is missing or ``|b - a| > max_chain``. For ``b < a`` the forward chain ``b -> a``
        is inverted. Frames must lie in ``[0, n_frames)`` (no negative indexing).
        """
        a, b = self._check_frame(a), self._check_frame(b)
        if a == b:
            return np.eye(3), CHAIN_SELF_INLIERS
        lo, hi = min(a, b), max(a, b)
        if hi - lo > self.max_chain or self._segment_start[hi] > lo:
            return None, 0
        H = self._forward(lo, hi)
        if a > b:
            H = _normalised(np.linalg.inv(H))
        return H, int(self._inliers[lo:hi].min())  # at most max_chain links
