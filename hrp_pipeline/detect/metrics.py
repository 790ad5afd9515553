"""Accuracy of detections against the synthetic ground truth (``metrics/detect.json``)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from hrp_pipeline.detect.base import box_array
from hrp_pipeline.detect.types import OBJECT_CONTACT


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of paired boxes (N, 4) in inclusive pixel bounds (x1, y1, x2, y2)."""
    a, b = np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4)
    ix = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]) + 1, 0, None)
    iy = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]) + 1, 0, None)
    inter = ix * iy
    area = lambda x: (x[:, 2] - x[:, 0] + 1) * (x[:, 3] - x[:, 1] + 1)  # noqa: E731
    union = area(a) + area(b) - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)


def _points(column: pd.Series) -> np.ndarray:
    return np.asarray([list(p) for p in column], dtype=np.float64).reshape(-1, 2)


def detection_metrics(detections: pd.DataFrame, truth: pd.DataFrame) -> dict:
    """Per-frame comparison; the synthetic clips have one hand, matched by side.

    - ``hand_box_iou_median``: over all frames; a frame where the hand was missed counts 0.
    - ``contact_state_accuracy``: object contact (100DOH states 3 or 4) vs none, per frame; a
      missed hand counts as no contact. ``contact_state_accuracy_exact`` compares the exact
      state (a single-frame detector cannot tell portable from fixed).
    - ``object_box_iou_median``: over frames in contact in the truth; no matched object counts 0.
    - ``wrist_error_px_median``: over frames with the hand detected.
    """
    det = detections.rename(columns=lambda c: f"det_{c}" if c not in ("clip_id", "frame_index") else c)
    merged = truth.merge(det, how="left", left_on=["clip_id", "frame_index", "hand_side"],
                         right_on=["clip_id", "frame_index", "det_hand_side"])
    merged = merged.drop_duplicates(["clip_id", "frame_index"])  # keep one hand per side
    found = merged.det_hand_box.notna().to_numpy()
    hand_iou = np.zeros(len(merged))
    if found.any():
        hand_iou[found] = box_iou(box_array(merged.hand_box[found]), box_array(merged.det_hand_box[found]))
    det_state = merged.det_contact_state.fillna(0).astype(int).to_numpy()
    true_state = merged.contact_state.astype(int).to_numpy()
    det_contact = np.isin(det_state, OBJECT_CONTACT)
    true_contact = np.isin(true_state, OBJECT_CONTACT)
    object_iou = np.zeros(int(true_contact.sum()))
    in_contact = merged[true_contact]
    has_obj = in_contact.det_has_object.fillna(False).astype(bool).to_numpy()
    if has_obj.any():
        object_iou[has_obj] = box_iou(box_array(in_contact.object_box[has_obj]),
                                      box_array(in_contact.det_object_box[has_obj]))
    wrist_error = np.linalg.norm(_points(merged.wrist_xy[found]) - _points(merged.det_wrist_xy[found]), axis=1)

    def median(x: np.ndarray) -> float | None:
        return float(np.median(x)) if len(x) else None

    def p90(x: np.ndarray) -> float | None:
        return float(np.percentile(x, 90)) if len(x) else None

    return {
        "hand_box_iou_median": median(hand_iou),
        "contact_state_accuracy": float(np.mean(det_contact == true_contact)) if len(merged) else None,
        "object_box_iou_median": median(object_iou),
        "wrist_error_px_median": median(wrist_error),
        "wrist_error_px_p90": p90(wrist_error),
        "hand_recall": float(found.mean()) if len(merged) else None,
        "contact_state_accuracy_exact": float(np.mean(det_state == true_state)) if len(merged) else None,
        "contact_precision": float(true_contact[det_contact].mean()) if det_contact.any() else None,
        "contact_recall": float(det_contact[true_contact].mean()) if true_contact.any() else None,
        "n_frames": int(len(merged)),
        "n_contact_frames": int(true_contact.sum()),
    }


#: Ground-truth columns (one value per clip) that the metrics are broken down by; ``source`` comes
#: from the manifest (:func:`with_source`).
GROUP_COLUMNS = ("source", "skin_band", "background_kind")


def with_source(truth: pd.DataFrame, manifest: pd.DataFrame) -> pd.DataFrame:
    """``truth`` with each clip's ``source`` from the manifest (for the ``by_source`` breakdown)."""
    sources = manifest.set_index("clip_id").source
    return truth.assign(source=truth.clip_id.map(sources).fillna("unknown"))


def by_group(truth: pd.DataFrame, metric, columns: tuple[str, ...] = GROUP_COLUMNS) -> dict:
    """``metric(clip_ids)`` for the clips of each value of each ground-truth column in ``columns``.

    Returns ``{"by_skin_band": {"dark": {...}, ...}, "by_background_kind": {...}}`` for the
    columns the truth has, values sorted, each with its ``n_clips``.
    """
    out = {}
    for column in columns:
        if column not in truth.columns:
            continue
        groups = truth.groupby(column).clip_id.unique()
        out[f"by_{column}"] = {str(value): {"n_clips": int(len(ids)), **metric(set(ids))}
                               for value, ids in sorted(groups.items())}
    return out
