"""Label quality against the synthetic ground truth (``metrics/labels_qa.json``).

Each label is compared with the same quantity computed from the truth: true homographies
(``plane_to_frame``), the true wrist, the true object box and the true contact points at the true
contact frame ``j*``. Errors are in pixels and as a fraction of the frame width.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from hrp_pipeline.detect.metrics import box_iou
from hrp_pipeline.extract.projection import project_box, project_points


def _stats(values: list[float], width: int, name: str) -> dict:
    x = np.asarray(values, float)
    if len(x) == 0:
        return {f"{name}_px_median": None, f"{name}_px_p90": None,
                f"{name}_frac_median": None, f"{name}_frac_p90": None}
    return {
        f"{name}_px_median": float(np.median(x)),
        f"{name}_px_p90": float(np.percentile(x, 90)),
        f"{name}_frac_median": float(np.median(x) / width),
        f"{name}_frac_p90": float(np.percentile(x, 90) / width),
    }


def label_qa(labels: pd.DataFrame, truth: pd.DataFrame, frame_hw: tuple[int, int], future_offset: int,
             homography_errors_px: list[float]) -> dict:
    h, w = frame_hw
    scale2 = np.array([w, h], float)
    scale4 = np.array([w, h, w, h], float)
    wrist_err, object_iou, contact_err = [], [], []
    false_contact = false_object = 0
    hand_expected = hand_covered = 0
    by_clip = {clip_id: rows.sort_values("frame_index") for clip_id, rows in truth.groupby("clip_id")}
    labelled = {clip_id: rows for clip_id, rows in labels.groupby("clip_id")}
    for clip_id, gt in by_clip.items():
        P = np.stack([np.asarray(p, float).reshape(3, 3) for p in gt.plane_to_frame])
        wrists = np.stack([np.asarray(p, float) for p in gt.wrist_xy])
        j = int(gt.contact_frame.iloc[0])
        n = len(gt)
        hand_expected += max(0, n - future_offset)
        rows = labelled.get(clip_id)
        if rows is None:
            continue
        for r in rows.itertuples():
            t = int(r.frame_index)
            if r.hand_mask:
                hand_covered += 1
                true = project_points(P[t] @ np.linalg.inv(P[t + future_offset]), wrists[t + future_offset][None])[0]
                wrist_err.append(float(np.linalg.norm(np.asarray(r.hand, float) * scale2 - true)))
            if r.object_mask:
                if j < 0:
                    false_object += 1
                    object_iou.append(0.0)
                else:
                    true_box = project_box(P[t] @ np.linalg.inv(P[j]), np.asarray(gt.object_box.iloc[j], float))
                    true_box = np.clip(true_box, 0, [w - 1, h - 1, w - 1, h - 1])
                    object_iou.append(float(box_iou(np.asarray(r.object, float) * scale4, true_box)[0]))
            if r.contact_mask:
                if j < 0:
                    false_contact += 1
                    continue
                true_points = np.asarray([list(p) for p in gt.contact_points.iloc[j]], float).reshape(-1, 2)
                true_points = project_points(P[t] @ np.linalg.inv(P[j]), true_points)
                means = np.asarray(r.contact, float).reshape(-1, 2) * scale2
                nearest = np.linalg.norm(means[:, None, :] - true_points[None, :, :], axis=2).min(axis=1)
                contact_err.append(float(nearest.mean()))
    return {
        **_stats(wrist_err, w, "wrist_error"),
        "object_iou_median": float(np.median(object_iou)) if object_iou else None,
        "object_iou_p10": float(np.percentile(object_iou, 10)) if object_iou else None,
        **_stats(contact_err, w, "contact_error"),
        **_stats(homography_errors_px, w, "homography_error"),
        "n_samples": int(len(labels)),
        "n_hand_labels": len(wrist_err),
        "n_object_labels": len(object_iou),
        "n_contact_labels": len(contact_err) + false_contact,
        "false_contact_labels": false_contact,
        "false_object_labels": false_object,
        "hand_label_coverage": hand_covered / hand_expected if hand_expected else None,
        "frame_width_px": w,
    }
