"""The ground truth a generated source records per clip: :class:`ClipTruth`, the 100DOH contact
codes it uses and the visible layers of ``ClipTruth.segmentation``.

Shared by the synthetic world (:mod:`hrp_pipeline.worlds.synthetic`; docs/design.md defines every
field) and sim_play (:mod:`hrp_pipeline.worlds.sim_play`); ingest writes it to
``ground_truth.parquet``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CONTACT_FIXED", "CONTACT_NONE", "CONTACT_PORTABLE", "SEG_ARM", "SEG_HAND", "SEG_OBJECT",
           "SEG_TABLE", "ClipTruth"]


#: 100DOH contact-state codes used by the generated sources.
CONTACT_NONE = 0
CONTACT_PORTABLE = 3
CONTACT_FIXED = 4

#: Values of :attr:`ClipTruth.segmentation` (visible layer per pixel; hand and forearm lie
#: over the object, the object over the table).
SEG_TABLE = 0
SEG_OBJECT = 1
SEG_HAND = 2
SEG_ARM = 3


@dataclass(frozen=True)
class ClipTruth:
    """Exact per-frame ground truth of a generated clip (frame pixels; fields defined in the
    :mod:`hrp_pipeline.worlds.synthetic` docstring)."""

    plane_to_frame: np.ndarray  # (T, 3, 3) float64: table-plane coords -> frame pixels
    wrist_xy: np.ndarray  # (T, 2) float32 (x, y), inside the frame
    hand_box: np.ndarray  # (T, 4) float32 x1, y1, x2, y2: palm + fingers + thumb, not the forearm
    hand_side: int  # 0 left, 1 right (100DOH convention)
    contact_state: np.ndarray  # (T,) int8: 0 none, 3 portable, 4 fixed (100DOH codes)
    object_box: np.ndarray  # (T, 4) float32: the whole object, including the part under the hand
    contact_frame: int  # first frame with contact_state in (3, 4); -1 if none
    contact_points: tuple[np.ndarray, ...]  # per frame (n_t, 2) float32 (x, y); (0, 2) without contact
    skin_rgb: np.ndarray  # (3,) float32 RGB 0..255: the hand's tone before shading and lighting
    skin_band: str  # "light" | "medium" | "dark" by the ITA of skin_rgb (looks.skin_band)
    background: str  # the table's photo ("skimage:coffee", "user:kitchen.jpg") or "procedural"
    background_kind: str  # photos.BACKGROUND_KINDS: skin_toned, neutral, wood, warm, cool, procedural
    #: (T, H, W) uint8 visible layer per pixel: SEG_TABLE, SEG_OBJECT, SEG_HAND or SEG_ARM.
    segmentation: np.ndarray | None = None
