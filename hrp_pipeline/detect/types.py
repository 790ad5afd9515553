"""What every detector returns: per-frame, per-hand detections in the 100DOH conventions.

Coordinates are pixels of the ingested frames (x right, y down); boxes are (x1, y1, x2, y2).
Contact states and sides follow 100DOH (docs/detections.md).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

#: 100DOH contact states (argmax of the 5-way contact head).
NO_CONTACT, SELF_CONTACT, OTHER_PERSON, PORTABLE, FIXED = range(5)
CONTACT_STATES = {NO_CONTACT: "none", SELF_CONTACT: "self", OTHER_PERSON: "other person",
                  PORTABLE: "portable", FIXED: "fixed"}
#: Contact with an object: the only states the labels use (paper, appendix "Data Pipeline").
OBJECT_CONTACT = (PORTABLE, FIXED)
LEFT, RIGHT = 0, 1

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class HandDetection:
    """One hand in one frame, with its matched active object if any."""

    frame_index: int
    side: int  # LEFT or RIGHT
    box: Box
    score: float
    contact_state: int  # one of CONTACT_STATES
    object_box: Box | None = None  # the matched active object, None when unmatched
    object_score: float = 0.0
    wrist_xy: tuple[float, float] | None = None  # None: no wrist from the detector (box centre used)


@dataclass
class ClipDetections:
    """A detector's output for one clip: the hands found, and what it skipped (reason -> count)."""

    clip_id: str
    hands: list[HandDetection] = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)
