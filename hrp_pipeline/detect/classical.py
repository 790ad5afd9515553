"""``classical``: a hand-object detector from colour segmentation, no learned weights.

The default detector for the synthetic source: skin components become hands (side, wrist, box), saturated
regions objects, their overlap contact; a second pass uses a clip skin model or seed clusters, and whatever
is implausible is counted in ``ClipDetections.skipped``, not passed on as a hand.
Entry points: :class:`ClassicalDetector`, :func:`detect_clip`, :func:`detect_frame`, :class:`ClassicalConfig`.
Design notes (the steps, checks, two passes, accuracy): docs/design.md, section hrp_pipeline/detect/classical.py.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from hrp_pipeline.config import POSITIVE, at_least, one_of, section, within
from hrp_pipeline.data import ClipStore
from hrp_pipeline.detect.base import ClipInfo, Detector
from hrp_pipeline.detect.seeds import ClipColours
from hrp_pipeline.detect.types import LEFT, NO_CONTACT, PORTABLE, RIGHT, ClipDetections, HandDetection
from hrp_pipeline.vision.skin import skin_mask
from hrp_pipeline.vision.skin_model import ClipSkinModel


#: How the second pass finds its first hands when the colour boxes give too few (docs/design.md).
BOOTSTRAPS = ("none", "clusters")


@section
class ClassicalConfig:
    max_hands: Annotated[int, at_least(1)] = 2
    min_hand_area: Annotated[float, within(0, 1, high_open=True)] = 0.01  # share of the frame a skin component needs to count as a hand
    hand_length_ratio: Annotated[float, POSITIVE] = 1.6  # wrist-to-fingertip length / widest cross-section (palm with thumb)
    min_object_saturation: Annotated[int, within(0, 255, low_open=False)] = 130  # HSV saturation (0-255) an object pixel needs
    min_object_area: Annotated[float, within(0, 1, high_open=True)] = 0.01  # share of the frame an object candidate needs
    contact_margin_px: Annotated[int, at_least(0)] = 2
    min_contact_area: float = 0.001  # share of the frame the hand-object touching region needs
    max_skin_share: Annotated[float, within(0, 1)] = 0.5  # a frame with more skin than this: cannot tell, skipped
    max_hand_area: Annotated[float, within(0, 1)] = 0.3  # share of the frame a hand with its forearm may cover
    max_object_area: Annotated[float, within(0, 1)] = 0.25  # share of the frame an object candidate may cover
    min_model_frames: Annotated[int, at_least(1)] = 5  # frames with plausible hands needed to learn the clip's skin colour
    bootstrap: Annotated[str, one_of(BOOTSTRAPS)] = "clusters"  # none | clusters: seed hands from colour clusters when the boxes see skin everywhere
    max_size_change: Annotated[float, POSITIVE] = 0.3  # seed-cluster hands: a box's area may differ this much from the clip median
    max_breadth_change: Annotated[float, POSITIVE] = 0.15  # a hand's breadth may differ this much from the clip's median (merged, broken)


@dataclass(frozen=True)
class _Hand:
    side: int
    box: tuple[float, float, float, float]
    wrist: tuple[float, float]
    tip: np.ndarray
    mask: np.ndarray  # the hand's pixels beyond the wrist (no forearm)
    score: float
    breadth: float  # this frame's widest cross-section of the distal part (palm with thumb), px


def _components(mask: np.ndarray, min_area: int, limit: int, max_area: int | None = None) -> list[np.ndarray]:
    """Boolean masks of the largest connected components with ``min_area`` to ``max_area`` pixels."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    areas = stats[:, cv2.CC_STAT_AREA]
    order = [i for i in sorted(range(1, n), key=lambda i: -areas[i]) if max_area is None or areas[i] <= max_area]
    return [labels == i for i in order[:limit] if areas[i] >= min_area]


def _border_entry(component: np.ndarray) -> tuple[np.ndarray, bool]:
    """Mean (x, y) of the component's pixels on the image border, and whether there are any."""
    h, w = component.shape
    ys, xs = np.nonzero(component)
    on_border = (xs == 0) | (ys == 0) | (xs == w - 1) | (ys == h - 1)
    if on_border.any():
        return np.array([xs[on_border].mean(), ys[on_border].mean()]), True
    lowest = np.argmax(ys)  # no border contact: take the pixel nearest the bottom as the arm end
    return np.array([xs[lowest], ys[lowest]], float), False


def analyse_hand(component: np.ndarray, hand_length_ratio: float,
                 breadths: Mapping[int, float] | None = None) -> _Hand | None:
    """Side, wrist and hand box of one skin component (hand with forearm).

    ``breadths``: the clip's hand breadth per side (:func:`clip_breadths`); the hand length is
    ``hand_length_ratio`` times it instead of times this frame's own widest cross-section.
    """
    h, w = component.shape
    ys, xs = np.nonzero(component)
    points = np.stack([xs, ys], axis=1).astype(np.float64)
    entry, touches_border = _border_entry(component)
    far = np.argmax(((points - entry) ** 2).sum(axis=1))
    tip = points[far]
    axis = tip - entry
    length = float(np.hypot(*axis))
    if length < 4:
        return None
    d = axis / length
    n = np.array([-d[1], d[0]])
    s = (points - entry) @ d  # position along the axis
    v = (points - entry) @ n  # across it
    # Width of each 1-px slice across the axis; the distal part (3 x the arm's width) holds the palm.
    bins = np.floor(s).astype(int)
    n_bins = bins.max() + 1
    lo = np.full(n_bins, np.inf)
    hi = np.full(n_bins, -np.inf)
    np.minimum.at(lo, bins, v)
    np.maximum.at(hi, bins, v)
    width = np.where(np.isfinite(lo), hi - lo + 1, 0)
    arm_width = float(np.median(width[: max(1, n_bins // 4)]))
    distal = width[max(0, n_bins - int(3 * arm_width)) :]
    breadth = float(distal.max())
    side = RIGHT if entry[0] >= (w - 1) / 2 else LEFT
    hand_length = hand_length_ratio * (breadths or {}).get(side, breadth)
    wrist_s = max(0.0, length - hand_length)
    # Across the axis, the wrist is the middle of the arm's cross-section there (the axis from the
    # entry point to the fingertip need not run down the middle of a turned or bent hand).
    k = min(n_bins - 1, int(wrist_s))
    middle = 0.5 * (lo[k] + hi[k]) if np.isfinite(lo[k]) else 0.0
    wrist = entry + wrist_s * d + middle * n
    hand_pixels = s >= wrist_s
    hand_mask = np.zeros_like(component)
    hand_mask[ys[hand_pixels], xs[hand_pixels]] = True
    hx, hy = xs[hand_pixels], ys[hand_pixels]
    box = (float(hx.min()), float(hy.min()), float(hx.max()), float(hy.max()))
    wrist_xy = (float(np.clip(wrist[0], 0, w - 1)), float(np.clip(wrist[1], 0, h - 1)))
    score = 1.0 if touches_border else 0.75  # an arm that never meets the border is less hand-like
    return _Hand(side, box, wrist_xy, tip, hand_mask, score, breadth)


#: More of the frame saturated (outside the skin) than this: saturation cannot single out an object.
_MAX_SATURATED_SHARE = 0.15


def object_candidates(frame: np.ndarray, skin: np.ndarray, config: ClassicalConfig,
                      skipped: Counter | None = None) -> list[np.ndarray]:
    """Masks of saturated, non-skin regions large enough to be objects.

    None where the scene itself is saturated (a photo table: more than 15 % of the frame outside
    the skin): saturation cannot tell the object there, so no object is reported rather than a
    patch of table (counted as ``objects_unknown_saturated_scene``).
    """
    saturation = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)[..., 1]
    mask = ((saturation >= config.min_object_saturation) & ~skin).astype(np.uint8)
    if mask.mean() > _MAX_SATURATED_SHARE:
        if skipped is not None:
            skipped["objects_unknown_saturated_scene"] += 1
        return []
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    area = frame.shape[0] * frame.shape[1]
    return _components(mask > 0, int(config.min_object_area * area), limit=8,
                       max_area=int(config.max_object_area * area))


def _box_of(mask: np.ndarray) -> tuple[float, float, float, float]:
    ys, xs = np.nonzero(mask)
    return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())


def _touches_border(component: np.ndarray) -> bool:
    return bool(component[0].any() or component[-1].any() or component[:, 0].any() or component[:, -1].any())


def hands_in(skin: np.ndarray, config: ClassicalConfig, skipped: Counter | None = None,
             breadths: Mapping[int, float] | None = None, clip_length: bool = True) -> list[_Hand]:
    """The plausible hands among a skin mask's components; the implausible ones are counted.

    ``breadths``: the clip's hand breadth per side (:func:`clip_breadths`). A hand whose own
    breadth strays more than ``max_breadth_change`` from it is dropped
    (``implausible_hand_shape``): a hand merged with a skin-coloured object it touches, or one
    broken up by shading. With ``clip_length`` the hand length follows the clip's breadth
    instead of the frame's own.
    """
    skipped = Counter() if skipped is None else skipped
    h, w = skin.shape
    if skin.mean() > config.max_skin_share:
        skipped["implausible_skin_share"] += 1
        return []
    hands = []
    for c in _components(skin, int(config.min_hand_area * h * w), config.max_hands):
        if c.mean() > config.max_hand_area:
            skipped["implausible_hand_area"] += 1
            continue
        if not _touches_border(c):
            skipped["implausible_hand_no_border"] += 1
            continue
        hand = analyse_hand(c, config.hand_length_ratio, breadths if clip_length else None)
        if hand is None:
            continue
        if breadths and hand.side in breadths and abs(hand.breadth / breadths[hand.side] - 1) > config.max_breadth_change:
            skipped["implausible_hand_shape"] += 1
        else:
            hands.append(hand)
    return hands


def clip_breadths(hands: Iterable[_Hand], max_change: float) -> dict[int, float]:
    """The clip's hand breadth per side: the median of its hands' breadths, then again of those
    within ``max_change`` of that median.

    A hand keeps its size through a clip, while one frame's widest cross-section jumps with the
    fingers' spread, blur and the mask's edge, and a hand merged with an object it touches is
    broader for as long as it touches it (the second median leaves those frames out).
    """
    by_side: dict[int, list[float]] = {}
    for hand in hands:
        by_side.setdefault(hand.side, []).append(hand.breadth)
    out = {}
    for side, values in by_side.items():
        values = np.asarray(values)
        first = np.median(values)
        near = values[np.abs(values / first - 1) <= max_change]
        out[side] = float(np.median(near)) if len(near) else float(first)
    return out


def detect_frame(frame: np.ndarray, config: ClassicalConfig, frame_index: int = 0, skin: np.ndarray | None = None,
                 skipped: Counter | None = None, colours: ClipColours | None = None,
                 breadths: Mapping[int, float] | None = None, clip_length: bool = True) -> list[HandDetection]:
    """Hands (with contact and active object) in one RGB frame.

    ``skin``: the frame's skin mask (default: the fixed colour boxes). Implausible findings are
    dropped and counted in ``skipped`` (docs/design.md). ``colours``: the clip's colour
    clusters, to look for objects there where saturation cannot single one out (photo tables).
    ``breadths``, ``clip_length``: the clip's hand breadths and their use (:func:`hands_in`).
    """
    skipped = Counter() if skipped is None else skipped
    skin = skin_mask(frame) if skin is None else skin
    return _with_objects(frame, hands_in(skin, config, skipped, breadths, clip_length), skin, config, frame_index,
                         skipped, colours)


def _with_objects(frame: np.ndarray, hands: list[_Hand], skin: np.ndarray, config: ClassicalConfig, frame_index: int,
                  skipped: Counter, colours: ClipColours | None) -> list[HandDetection]:
    """The frame's hands as detections, each with its contact state and active object (:func:`detect_frame`)."""
    h, w = skin.shape
    objects = object_candidates(frame, skin, config, skipped) if hands else []
    if hands and not objects and colours is not None:
        area = (config.min_object_area, config.max_object_area)
        objects = [obj for hand in hands for obj in colours.objects_near(frame_index, skin, hand.tip, area)]
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * config.contact_margin_px + 1,) * 2)
    out = []
    for hand in hands:
        state, object_box = NO_CONTACT, None
        if objects:
            distances = []
            for obj in objects:
                oy, ox = np.nonzero(obj)
                distances.append(np.min((ox - hand.tip[0]) ** 2 + (oy - hand.tip[1]) ** 2))
            nearest = objects[int(np.argmin(distances))]
            touching = cv2.dilate(hand.mask.astype(np.uint8), kernel).astype(bool) & nearest
            if touching.sum() >= config.min_contact_area * h * w:
                state, object_box = PORTABLE, _box_of(nearest)
        out.append(HandDetection(frame_index, hand.side, hand.box, hand.score, state, object_box,
                                 1.0 if object_box else 0.0, hand.wrist))
    return out


def _detect_pass(clip_id: str, frames: np.ndarray, skins: Sequence[np.ndarray | None], config: ClassicalConfig,
                 colours: ClipColours | None = None, clip_length: bool = True,
                 alone: Sequence[list[_Hand]] | None = None) -> ClipDetections:
    """:func:`detect_frame` on every frame with its skin mask (``None``: no hand there), with the
    clip's hand breadths (:func:`clip_breadths`) measured first from every frame's hands alone
    (``alone``: those hands, where an earlier pass over the same masks already found them)."""
    if alone is None:
        alone = [[] if skin is None else hands_in(skin, config) for skin in skins]
    breadths = clip_breadths((hand for hands in alone for hand in hands), config.max_breadth_change)
    result = ClipDetections(clip_id)
    for t, (frame, skin) in enumerate(zip(frames, skins)):
        if skin is not None:
            result.hands.extend(detect_frame(frame, config, t, skin, result.skipped, colours, breadths, clip_length))
    return result


#: Median share of skin pixels away from the hands above which the colour boxes are not trusted.
_MAX_STRAY_SKIN = 0.02


def _stray_skin_share(skin: np.ndarray, boxes: np.ndarray) -> float:
    """Share of the pixels outside the hands' boxes (grown by their size) that are skin.

    (Coarser than :func:`hrp_pipeline.vision.skin_model.stray_skin_share`, which follows the
    forearm: here the grown boxes stand in for it, and the detector's figures were measured so.)
    """
    h, w = skin.shape
    near = np.zeros_like(skin)
    for x1, y1, x2, y2 in boxes:
        bw, bh = x2 - x1 + 1, y2 - y1 + 1
        near[max(0, int(y1 - bh)):int(y2 + bh) + 1, max(0, int(x1 - bw)):int(x2 + bw) + 1] = True
    far = ~near
    return float(skin[far].mean()) if far.any() else 0.0


def detect_clip(clip_id: str, frames: np.ndarray, config: ClassicalConfig) -> ClipDetections:
    """One clip's detections: the colour boxes, else the clip's learned skin, else seed clusters
    (docs/design.md); whichever pass stands is run with the clip's hand breadths (:func:`hands_in`)."""
    first = ClipDetections(clip_id)
    skins, alone, per_frame, stray = [], [], [], []
    for t, frame in enumerate(frames):
        skins.append(skin_mask(frame))
        alone.append(hands_in(skins[-1], config, first.skipped))
        found = _with_objects(frame, alone[-1], skins[-1], config, t, first.skipped, None)
        first.hands.extend(found)
        per_frame.append(np.asarray([hand.box for hand in found], np.float64).reshape(-1, 4))
        stray.append(_stray_skin_share(skins[-1], per_frame[-1]))
    # Where the colour boxes isolate the hands (no frame skipped, next to no skin elsewhere), the
    # first pass stands; otherwise learn this clip's skin colour from its plausible hands. The
    # boxes' clean masks measure each frame's hand breadth well (it follows the camera's zoom);
    # the learned colours' and the clusters' masks have ragged edges, so the clip's breadth
    # sets the hand length there.
    if not first.skipped and np.median(stray) <= _MAX_STRAY_SKIN:
        # The hands stand out; where no object does by saturation (dull objects, a photo
        # table), look for objects among the clip's colour clusters instead.
        found_objects = any(hand.object_box is not None for hand in first.hands)
        colours = None if found_objects else ClipColours.of(frames)
        return _detect_pass(clip_id, frames, skins, config, colours, clip_length=False, alone=alone)
    if sum(len(boxes) > 0 for boxes in per_frame) < config.min_model_frames:
        if config.bootstrap == "clusters":
            return _detect_by_clusters(clip_id, frames, config, first.skipped)
        return _detect_pass(clip_id, frames, skins, config, alone=alone)
    model = ClipSkinModel.fit(frames, per_frame)
    if model is None:
        return _detect_pass(clip_id, frames, skins, config, alone=alone)
    return _detect_pass(clip_id, frames, [model.mask(frame) for frame in frames], config)


def _detect_by_clusters(clip_id: str, frames: np.ndarray, config: ClassicalConfig, skipped: Counter) -> ClipDetections:
    """Hands from the seed cluster's arm-like component, in the frames that have exactly one.

    The component is the frame's skin mask for :func:`detect_frame`; frames without one (the
    hand merged with or broken by the table's colours) get no hand and are counted
    (``cannot_tell_no_arm_like_component``), as are clips with no seed cluster
    (``cannot_tell_no_seed_hands``).
    """
    colours = ClipColours.of(frames)
    seeds = colours.seed_components(config.min_model_frames, frame_step=1)
    if not seeds:
        result = ClipDetections(clip_id, skipped=skipped.copy())
        result.skipped["cannot_tell_no_seed_hands"] += 1
        return result
    model = ClipSkinModel.fit_masks(frames, seeds)
    skins = [None if t not in seeds else seeds[t] if model is None else _grown(seeds[t], model.mask(frame))
             for t, frame in enumerate(frames)]
    result = _detect_pass(clip_id, frames, skins, config, colours=colours)
    result.skipped["cannot_tell_no_arm_like_component"] += sum(skin is None for skin in skins)
    result.hands = _consistent_size(result.hands, config.max_size_change, result.skipped)
    return result


#: A seed component grows by at most this many pixels into skin of its own learned colour.
_GROW_PX = 4


def _grown(seed: np.ndarray, skin: np.ndarray) -> np.ndarray:
    """``seed`` plus the pixels of ``skin`` within ``_GROW_PX`` of it (fingertips or shaded edges
    that fell into another colour cluster), as one component."""
    near = cv2.dilate(seed.astype(np.uint8), np.ones((2 * _GROW_PX + 1,) * 2, np.uint8)).astype(bool)
    grown = (seed | (skin & near)).astype(np.uint8)
    n, labels = cv2.connectedComponents(grown, connectivity=8)
    keep = np.unique(labels[seed])
    return np.isin(labels, keep[keep > 0])


def _consistent_size(hands: list[HandDetection], max_change: float, skipped: Counter) -> list[HandDetection]:
    """Hands whose box area is within ``max_change`` (relative) of the clip's median per side.

    A hand keeps its size through a clip (the camera's zoom changes it by a few percent); a
    box much larger or smaller is a hand merged with the table or broken up: dropped, counted
    as ``implausible_hand_size``.
    """
    area = lambda b: (b[2] - b[0] + 1) * (b[3] - b[1] + 1)  # noqa: E731
    kept = []
    for side in {hand.side for hand in hands}:
        mine = [hand for hand in hands if hand.side == side]
        median = float(np.median([area(hand.box) for hand in mine]))
        for hand in mine:
            if abs(area(hand.box) / median - 1) <= max_change:
                kept.append(hand)
            else:
                skipped["implausible_hand_size"] += 1
    return sorted(kept, key=lambda hand: (hand.frame_index, hand.side))


class ClassicalDetector(Detector):
    name = "classical"
    libraries = ("numpy", "opencv-python-headless")  # colour conversion, morphology, contours

    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        return detect_clip(clip.clip_id, store.frames(clip.clip_id), self.config)
