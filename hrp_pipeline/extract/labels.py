"""The three affordance labels of every frame of one clip (paper: "Extracting Affordance Labels").

:func:`clip_labels` gives the sample frames of a clip their contact points, future wrist and active-object
box, each with a mask (:class:`ClipLabels`); :func:`tracks_of` and :func:`first_contact` read the detections.
Design notes (each label, which hand, when a label is masked): docs/design.md,
section hrp_pipeline/extract/labels.py.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from hrp_pipeline.detect.types import OBJECT_CONTACT, RIGHT
from hrp_pipeline.extract.config import ExtractConfig
from hrp_pipeline.extract.contacts import contact_means, contact_points
from hrp_pipeline.extract.homography import HomographyChain, background_mask
from hrp_pipeline.extract.projection import project_box, project_points
from hrp_pipeline.extract.smoothing import smooth_contact, smooth_track, track_outliers
from hrp_pipeline.vision.skin import skin_mask
from hrp_pipeline.vision.skin_model import ClipSkinModel, boxes_isolate_skin, hand_connected_skin, valid_boxes

#: Skin connected to the hand boxes covering more than this share of a frame is not a forearm
#: (a skin-toned counter touching the hand): the frame's forearm is then left unmasked (counted).
FOREARM_MAX_SHARE = 0.25
#: Mask margin (px) of the second try of a frame pair left without a homography (see
#: :meth:`HomographyChain.from_frames`).
RETRY_MARGIN_PX = 1


@dataclass
class Track:
    """One side's detections, one per frame (the best-scoring), sorted by frame."""

    side: int
    frames: np.ndarray  # (N,) int
    hand_boxes: np.ndarray  # (N, 4)
    wrists: np.ndarray  # (N, 2)
    in_contact: np.ndarray  # (N,) bool: object contact with a matched object
    object_boxes: np.ndarray  # (N, 4), zeros where no object


def tracks_of(detections: pd.DataFrame) -> dict[int, Track]:
    """Per-side tracks of one clip's detections table rows."""
    tracks = {}
    if detections.empty:
        return tracks
    # Rows with a non-finite hand box or wrist are unusable; a non-finite object box means no object.
    finite = lambda col: detections[col].map(lambda v: bool(np.isfinite(np.asarray(v, float)).all()))  # noqa: E731
    detections = detections[finite("hand_box") & finite("wrist_xy")]
    detections = detections.assign(has_object=detections.has_object & finite("object_box"))
    if detections.empty:
        return tracks
    best = detections.sort_values("hand_score", ascending=False, kind="stable")
    best = best.drop_duplicates(["frame_index", "hand_side"]).sort_values("frame_index", kind="stable")
    for side, rows in best.groupby("hand_side"):
        stack = lambda col: np.asarray([list(v) for v in rows[col]], np.float64)  # noqa: E731
        tracks[int(side)] = Track(
            side=int(side),
            frames=rows.frame_index.to_numpy(int),
            hand_boxes=stack("hand_box").reshape(-1, 4),
            wrists=stack("wrist_xy").reshape(-1, 2),
            in_contact=(rows.contact_state.isin(OBJECT_CONTACT) & rows.has_object).to_numpy(bool),
            object_boxes=stack("object_box").reshape(-1, 4),
        )
    return tracks


def first_contact(track: Track, n_frames: int, config: ExtractConfig) -> int | None:
    """Index into ``track`` of the first smoothed contact that has a matched object, or None."""
    dense = np.zeros(n_frames, bool)
    dense[track.frames] = track.in_contact
    smoothed = smooth_contact(np.arange(n_frames), dense, config.smoothing_window, config.smoothing_polyorder)
    candidates = np.flatnonzero(smoothed[track.frames] & track.in_contact)
    return int(candidates[0]) if len(candidates) else None


@dataclass
class ClipLabels:
    columns: dict[str, list]
    contact_frame: int
    hand_side: int
    counts: Counter = field(default_factory=Counter)  # why labels were masked
    homography_errors_px: list[float] = field(default_factory=list)  # vs ground truth, if given
    seconds: dict = field(default_factory=dict)  # time spent: SIFT, SIFT+matching+homographies, total
    #: Per-clip quality (contract ``CLIP_QA_SCHEMA`` columns but clip_id): homography share,
    #: label coverage, skin-model ambiguity, frames whose forearm mask was implausible.
    stats: dict = field(default_factory=dict)


def _inside(points: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    h, w = hw
    return np.isfinite(points).all(axis=1) & (points[:, 0] >= 0) & (points[:, 0] <= w - 1) & \
        (points[:, 1] >= 0) & (points[:, 1] <= h - 1)


def _skin_function(model: ClipSkinModel | None, frames: np.ndarray, hand_boxes: list[np.ndarray]):
    """frame -> skin mask: the colour boxes where they see skin only at the hands (or no model
    could be learned), else the clip's learned model."""
    return skin_mask if model is None or boxes_isolate_skin(frames, hand_boxes) else model.mask


def _grid(hw: tuple[int, int], n: int = 5) -> np.ndarray:
    h, w = hw
    xs, ys = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def clip_labels(
    clip_id: str,
    frames: np.ndarray,
    detections: pd.DataFrame,
    config: ExtractConfig,
    true_plane_to_frame: np.ndarray | None = None,
) -> ClipLabels:
    """Label rows (contract ``LABELS_SCHEMA`` columns) for the sample frames of one clip.

    The clip's active hand and its first contact, the background masks and homography chain,
    then per sample frame the three labels (:func:`_contact_label`, :func:`_hand_label`,
    :func:`_object_label`). ``true_plane_to_frame`` (synthetic clips) only adds the homography QA errors.
    """
    start = time.perf_counter()
    n_frames, h, w = frames.shape[:3]
    counts: Counter = Counter()
    tracks = tracks_of(detections)
    active, contact_index, contact_frame = _active_hand(tracks, n_frames, config)
    hand_side = -1 if active is None else active

    background = _Background.of(frames, detections, config)
    chain_start = time.perf_counter()
    chain = HomographyChain.from_frames(frames, background.masks, config.homography,
                                        retry_masks=background.tight_masks)
    chain_seconds = time.perf_counter() - chain_start

    points_j, object_j, points_frame = _contact_evidence(frames, tracks, active, contact_index, contact_frame,
                                                         background.skin_of, config, counts)
    wrist_at = _smoothed_wrists(tracks, active, config, w)
    clip = _Clip(frames.shape[1:3], np.array([w, h], np.float64), n_frames, chain, counts)

    columns: dict[str, list] = {name: [] for name in (
        "clip_id", "frame_index", "contact", "contact_mask", "hand", "hand_mask", "object", "object_mask",
        "contact_inliers", "hand_inliers", "object_inliers", "contact_frame", "hand_side")}
    homography_errors: list[float] = []
    for t in range(0, n_frames, config.frame_stride):
        contact, contact_ok, contact_q = _contact_label(clip, t, points_j, points_frame, contact_frame, config)
        hand, hand_ok, hand_q = _hand_label(clip, t, wrist_at, config.future_offset, true_plane_to_frame,
                                            homography_errors)
        obj, obj_ok, obj_q = _object_label(clip, t, object_j, contact_frame)
        if config.sample_frames == "labelled" and not (contact_ok or hand_ok or obj_ok):
            continue
        for name, value in (("clip_id", clip_id), ("frame_index", t), ("contact", contact),
                            ("contact_mask", contact_ok), ("hand", hand), ("hand_mask", hand_ok),
                            ("object", obj), ("object_mask", obj_ok), ("contact_inliers", contact_q),
                            ("hand_inliers", hand_q), ("object_inliers", obj_q),
                            ("contact_frame", contact_frame), ("hand_side", hand_side)):
            columns[name].append(value)
    seconds = {"sift": chain.sift_seconds, "homography": chain_seconds, "total": time.perf_counter() - start}
    stats = _clip_stats(columns, chain, n_frames, config, contact_frame, background)
    return ClipLabels(columns, contact_frame, hand_side, counts, homography_errors, seconds, stats)


def _active_hand(tracks: dict, n_frames: int, config: ExtractConfig) -> tuple[int | None, int | None, int]:
    """The label hand (the first to touch; else the longest track, right first) and its first contact."""
    contact_frame, active, contact_index = -1, None, None
    for side in sorted(tracks, key=lambda s: (s != RIGHT)):
        index = first_contact(tracks[side], n_frames, config)
        if index is not None and (active is None or tracks[side].frames[index] < contact_frame):
            active, contact_index, contact_frame = side, index, int(tracks[side].frames[index])
    if active is None and tracks:
        active = max(sorted(tracks, key=lambda s: (s != RIGHT)), key=lambda s: len(tracks[s].frames))
    return active, contact_index, contact_frame


@dataclass
class _Background:
    """Per-frame masks of the background for the homographies: hands, forearms and active objects
    masked out. Skin is learned per clip from the hand boxes (never the whole-frame colour test,
    which calls wood and warm light skin), and only skin connected to a hand box is masked, capped
    in area."""

    masks: list
    tight_masks: list
    skin_model: object
    skin_of: Callable
    forearm_implausible: int  # frames whose hand-connected skin was too large to be a forearm

    @classmethod
    def of(cls, frames: np.ndarray, detections: pd.DataFrame, config: ExtractConfig) -> _Background:
        n_frames, hw = len(frames), frames.shape[1:3]
        by_frame = {f: rows for f, rows in detections.groupby("frame_index")} if not detections.empty else {}
        hand_boxes = [valid_boxes(by_frame[t].hand_box) if t in by_frame else np.zeros((0, 4))
                      for t in range(n_frames)]
        skin_model = ClipSkinModel.fit(frames, hand_boxes)
        skin_of = _skin_function(skin_model, frames, hand_boxes)
        masks, tight_masks, forearm_implausible = [], [], 0
        margin = config.homography.mask_margin_px
        tight_margin = min(margin, RETRY_MARGIN_PX)
        for t in range(n_frames):
            boxes = hand_boxes[t]
            if t in by_frame:
                rows = by_frame[t]
                objects = valid_boxes([b for b, o in zip(rows.object_box, rows.has_object) if o])
                boxes = np.concatenate([boxes, objects])
            mask = background_mask(hw, boxes, margin)
            tight = background_mask(hw, boxes, tight_margin)
            if len(hand_boxes[t]):
                arm = hand_connected_skin(skin_of(frames[t]), hand_boxes[t], FOREARM_MAX_SHARE)
                if arm is None:
                    forearm_implausible += 1
                else:
                    arm = arm.astype(np.uint8)
                    mask[cv2.dilate(arm, np.ones((2 * margin + 1,) * 2, np.uint8)) > 0] = 0
                    tight[cv2.dilate(arm, np.ones((2 * tight_margin + 1,) * 2, np.uint8)) > 0] = 0
            masks.append(mask)
            tight_masks.append(tight)
        return cls(masks, tight_masks, skin_model, skin_of, forearm_implausible)


def _contact_evidence(frames, tracks, active, contact_index, contact_frame, skin_of, config: ExtractConfig,
                      counts: Counter) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Contact points and the object box at the contact frame. At the very first contact the hand
    may only graze the object: the points come from the first frame of the contact (up to
    ``contact_search_frames`` later) that has enough of them."""
    points_j, object_j, points_frame = np.empty((0, 2)), None, contact_frame
    if contact_index is None:
        return points_j, object_j, points_frame
    track = tracks[active]
    object_j = track.object_boxes[contact_index]
    last = contact_index
    while last + 1 < len(track.frames) and track.frames[last + 1] - contact_frame <= config.contact_search_frames:
        last += 1
    for i in range(contact_index, last + 1):
        if not track.in_contact[i]:
            continue
        f = int(track.frames[i])
        points = contact_points(frames[f], track.hand_boxes[i], track.object_boxes[i],
                                config.min_contact_points, skin_of(frames[f]))
        if len(points) >= config.min_contact_points:
            return points, object_j, f
    counts["contact_too_few_points_at_contact_frame"] += 1
    return points_j, object_j, points_frame


def _smoothed_wrists(tracks, active, config: ExtractConfig, width: int) -> dict[int, np.ndarray]:
    """The label hand's smoothed wrist, by frame (outlier wrists dropped first)."""
    if active is None:
        return {}
    track = tracks[active]
    keep = ~track_outliers(track.frames, track.wrists, config.max_wrist_jump * width, config.smoothing_window)
    frames_kept = track.frames[keep]
    smoothed = smooth_track(frames_kept, track.wrists[keep], config.smoothing_window, config.smoothing_polyorder)
    return {int(f): smoothed[i] for i, f in enumerate(frames_kept)}


@dataclass
class _Clip:
    """What the three per-frame labels share: the frame size, the homographies, the skip counts."""

    hw: tuple[int, int]
    scale: np.ndarray  # (width, height): pixels to shares of the frame
    n_frames: int
    chain: HomographyChain
    counts: Counter


def _contact_label(clip: _Clip, t: int, points_j: np.ndarray, points_frame: int, contact_frame: int,
                   config: ExtractConfig) -> tuple[list[float], bool, int]:
    """The 5 GMM means of the contact points projected into frame ``t`` (before contact, as the paper)."""
    zeros = [0.0] * (2 * config.contact_modes)
    wants = contact_frame >= 0 and (config.contact_label_frames == "all" or t < contact_frame)
    if not (wants and len(points_j) >= config.min_contact_points):
        return zeros, False, 0
    H, q = clip.chain.between(points_frame, t)
    if H is None:
        clip.counts["contact_no_homography"] += 1
        return zeros, False, 0
    projected = project_points(H, points_j)
    projected = projected[_inside(projected, clip.hw)]
    means = contact_means(projected, config.contact_modes, config.seed) \
        if len(projected) >= config.min_contact_points else None
    if means is None:
        clip.counts["contact_too_few_points_in_frame"] += 1
        return zeros, False, 0
    return (means / clip.scale).ravel().tolist(), True, q


def _hand_label(clip: _Clip, t: int, wrist_at: dict, k: int, true_plane_to_frame: np.ndarray | None,
                homography_errors: list[float]) -> tuple[list[float], bool, int]:
    """The wrist at ``t + k`` projected into frame ``t`` (and, with ground truth, the homography's error)."""
    none = [0.0, 0.0], False, 0
    if t + k >= clip.n_frames:
        clip.counts["hand_past_clip_end"] += 1
        return none
    if t + k not in wrist_at:
        clip.counts["hand_not_detected_at_t_plus_k"] += 1
        return none
    H, q = clip.chain.between(t + k, t)
    if H is None:
        clip.counts["hand_no_homography"] += 1
        return none
    wrist = project_points(H, wrist_at[t + k][None])
    if not _inside(wrist, clip.hw)[0]:
        clip.counts["hand_outside_frame"] += 1
        return none
    if true_plane_to_frame is not None:
        truth = true_plane_to_frame[t] @ np.linalg.inv(true_plane_to_frame[t + k])
        grid = _grid(clip.hw)
        homography_errors.append(float(np.median(np.linalg.norm(
            project_points(H, grid) - project_points(truth, grid), axis=1))))
    return (wrist[0] / clip.scale).tolist(), True, q


def _object_label(clip: _Clip, t: int, object_j: np.ndarray | None, contact_frame: int
                  ) -> tuple[list[float], bool, int]:
    """The active object's box at the contact frame projected into frame ``t``, clipped to the frame."""
    none = [0.0] * 4, False, 0
    if object_j is None:
        return none
    H, q = clip.chain.between(contact_frame, t)
    if H is None:
        clip.counts["object_no_homography"] += 1
        return none
    box = project_box(H, object_j)
    if not np.isfinite(box).all():
        clip.counts["object_outside_frame"] += 1
        return none
    h, w = clip.hw
    x1, y1 = max(box[0], 0.0), max(box[1], 0.0)
    x2, y2 = min(box[2], w - 1.0), min(box[3], h - 1.0)
    if x2 <= x1 or y2 <= y1:
        clip.counts["object_outside_frame"] += 1
        return none
    return [x1 / w, y1 / h, x2 / w, y2 / h], True, q


def _clip_stats(columns: dict, chain: HomographyChain, n_frames: int, config: ExtractConfig, contact_frame: int,
                background: _Background) -> dict:
    n_links = max(1, n_frames - 1)
    n_rows = len(columns["clip_id"])
    hand_possible = sum(1 for t in range(0, n_frames, config.frame_stride) if t + config.future_offset < n_frames)
    return {
        "n_frames": n_frames,
        "homography_share": sum(p.H is not None for p in chain.pairs) / n_links if n_frames > 1 else 1.0,
        "contact_labels": int(np.sum(columns["contact_mask"])) if n_rows else 0,
        "hand_labels": int(np.sum(columns["hand_mask"])) if n_rows else 0,
        "object_labels": int(np.sum(columns["object_mask"])) if n_rows else 0,
        "hand_possible": hand_possible,
        "hand_coverage": (int(np.sum(columns["hand_mask"])) / hand_possible) if hand_possible else None,
        "has_contact": contact_frame >= 0,
        "skin_ambiguity": None if background.skin_model is None else background.skin_model.ambiguity,
        "forearm_mask_implausible": background.forearm_implausible,
    }
