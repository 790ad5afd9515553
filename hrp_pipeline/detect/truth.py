"""The ``truth`` detector: a generated source's ground truth written as detections.

An upper-bound reference, not a detector: for clips of the generated sources (``synthetic``,
``sim_play``), whose ingest recorded exact per-frame ground truth, it writes what a perfect
100DOH-style detector would (the true hand box, side, wrist and contact state; the true object
box while in contact, as 100DOH reports the active object), so that the study can run HRP on true
labels beside HRP on detected ones and tell a weak detector from a weak method. Any other
source (``video_dir``, ``ego4d``) has no ground truth and is refused before any work, by name.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hrp_pipeline.data import ClipStore
from hrp_pipeline.detect.base import ClipInfo, Detector
from hrp_pipeline.detect.doh import DetectionInputError
from hrp_pipeline.detect.types import OBJECT_CONTACT, ClipDetections, HandDetection

#: The sources whose ingest records ground truth.
GENERATED_SOURCES = ("synthetic", "sim_play")


@dataclass(frozen=True)
class TruthConfig:
    """No params: the truth is what it is."""


class TruthDetector(Detector):
    name = "truth"

    def check_inputs(self, clips: list[ClipInfo]) -> list[str]:
        other = sorted({c.source for c in clips} - set(GENERATED_SOURCES))
        if other:
            first = next(c.clip_id for c in clips if c.source in other)
            raise DetectionInputError(
                f"detector 'truth' writes a generated source's ground truth; clip {first} comes from "
                f"{', '.join(other)}, which has none (use truth with ingest.source synthetic or sim_play, "
                f"or a real detector: classical, doh, doh_arrays, epic_hoa)")
        return []

    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        truth = store.ground_truth()
        rows = truth[truth["clip_id"] == clip.clip_id].sort_values("frame_index")
        if len(rows) != clip.n_frames:
            raise DetectionInputError(f"clip {clip.clip_id}: {len(rows)} ground-truth rows for {clip.n_frames} "
                                      f"frames (re-run ingest)")
        hands = []
        for r in rows.itertuples():
            box = tuple(float(v) for v in r.hand_box)
            if box[2] <= box[0] or box[3] <= box[1]:
                continue  # the hand is out of the frame
            contact = int(r.contact_state)
            in_contact = contact in OBJECT_CONTACT
            object_box = tuple(float(v) for v in r.object_box) if in_contact else None
            hands.append(HandDetection(frame_index=int(r.frame_index), side=int(r.hand_side), box=box, score=1.0,
                                       contact_state=contact, object_box=object_box,
                                       object_score=1.0 if in_contact else 0.0,
                                       wrist_xy=tuple(float(v) for v in np.asarray(r.wrist_xy))))
        return ClipDetections(clip.clip_id, hands)
