"""100DOH detector conventions as pure functions on arrays (docs/detections.md).

The public 100 Days of Hands detector returns, per image, two ``N x 10`` arrays ``hand_dets``
and ``obj_dets`` with the columns

    [x1, y1, x2, y2, score, contact_state, offset_mag, offset_dx, offset_dy, lr]

in pixels of the image it saw (x right, y down, boxes spanning ``[0, width] x [0, height]``).
Object rows carry only a box and a score. This module validates such arrays (dropping and
counting bad rows), applies the score thresholds, matches hands to their active objects by the
detector's own rule, and scales coordinates to the ingested frame size. The importers
(:mod:`~hrp_pipeline.detect.doh_arrays`, :mod:`~hrp_pipeline.detect.epic_hoa`) do the file
reading and call :func:`frame_hands` once per frame.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Literal

import numpy as np

from hrp_pipeline.detect.types import CONTACT_STATES, LEFT, RIGHT, HandDetection

#: Columns of a 100DOH detection row.
X1, Y1, X2, Y2, SCORE, CONTACT, OFFSET_MAG, OFFSET_DX, OFFSET_DY, SIDE = range(10)
N_COLUMNS = 10
#: The public detector's scale of ``offset_mag``: target = centre + mag * 10000 * (dx, dy) px.
OFFSET_SCALE = 10000.0
DEFAULT_THRESHOLD = 0.5

#: Reasons a row is dropped by :func:`validate_rows`, in the order they are tested (a row is
#: counted once, under the first reason that applies).
DROP_REASONS = ("non_finite", "bad_score", "empty_box", "bad_contact_state", "bad_side", "outside_frame")

Kind = Literal["hand", "object"]


class DetectionInputError(ValueError):
    """A detection file cannot be used as it is; the message names the file and, where it
    matters, the frame: ``DetectionInputError(path, detail, frame)`` reads
    ``"<path>, frame <frame>: <detail>"``. With one argument it is the whole message, for input
    problems that concern no file (``path`` is then None)."""

    def __init__(self, path: str | Path, detail: str | None = None, frame: int | str | None = None) -> None:
        if detail is None:
            self.path, self.frame, self.detail = None, frame, str(path)
            super().__init__(self.detail)
            return
        self.path = Path(path)
        self.frame = frame
        self.detail = detail
        where = f"{self.path}" if frame is None else f"{self.path}, frame {frame}"
        super().__init__(f"{where}: {detail}")

    def __reduce__(self):  # keep path and frame when a worker process sends the error back
        if self.path is None:
            return type(self), (self.detail, None, self.frame)
        return type(self), (str(self.path), self.detail, self.frame)


def _check_hw(hw: tuple[int, int] | tuple[float, float], name: str) -> tuple[float, float]:
    height, width = (float(v) for v in hw)
    if not (np.isfinite(height) and np.isfinite(width) and height > 0 and width > 0):
        raise ValueError(f"{name} must be a positive (height, width), got {hw!r}")
    return height, width


def as_rows(rows: object, *, path: str | Path, frame: int | str | None) -> np.ndarray:
    """``rows`` as a float64 ``N x 10`` array; an empty array of any shape means no rows.

    Raises :class:`DetectionInputError` for a non-numeric array or a wrong ndim/width.
    """
    array = np.asarray(rows)
    if array.dtype.kind not in "biuf":
        raise DetectionInputError(path, f"detections must be a numeric array, got dtype {array.dtype}", frame)
    if array.size == 0:
        return np.zeros((0, N_COLUMNS))
    if array.ndim != 2 or array.shape[1] != N_COLUMNS:
        raise DetectionInputError(
            path, f"detections must be an N x {N_COLUMNS} array "
            "[x1, y1, x2, y2, score, contact_state, offset_mag, offset_dx, offset_dy, lr], "
            f"got shape {array.shape}", frame)
    return array.astype(np.float64)


def _is_integral_in(values: np.ndarray, allowed: range) -> np.ndarray:
    return (values == np.round(values)) & (values >= allowed.start) & (values < allowed.stop)


def validate_rows(
    rows: object,
    image_hw: tuple[int, int],
    *,
    kind: Kind,
    path: str | Path,
    frame: int | str | None,
) -> tuple[np.ndarray, Counter]:
    """Check 100DOH rows against an image of ``image_hw = (height, width)`` pixels.

    Returns the kept rows (float64, ``M x 10``, boxes clipped to the image) and a Counter of the
    dropped rows by reason (:data:`DROP_REASONS`): NaN/inf values, a score outside [0, 1],
    ``x2 <= x1`` or ``y2 <= y1``, a contact state or side that is not an integer in range (hand
    rows only: object rows carry only box and score), or a box entirely outside the image.
    A wrong ndim/width raises :class:`DetectionInputError` naming ``path`` and ``frame``.
    """
    height, width = _check_hw(image_hw, "image_hw")
    array = as_rows(rows, path=path, frame=frame)
    meaningful = array if kind == "hand" else array[:, : SCORE + 1]
    tests = {
        "non_finite": ~np.isfinite(meaningful).all(axis=1),
        "bad_score": ~((array[:, SCORE] >= 0) & (array[:, SCORE] <= 1)),
        "empty_box": ~((array[:, X2] > array[:, X1]) & (array[:, Y2] > array[:, Y1])),
        "bad_contact_state": ~_is_integral_in(array[:, CONTACT], range(len(CONTACT_STATES))),
        "bad_side": ~_is_integral_in(array[:, SIDE], range(LEFT, RIGHT + 1)),
        "outside_frame": ((array[:, X2] <= 0) | (array[:, X1] >= width)
                          | (array[:, Y2] <= 0) | (array[:, Y1] >= height)),
    }
    if kind == "object":
        del tests["bad_contact_state"], tests["bad_side"]
    dropped = Counter()
    keep = np.ones(len(array), bool)
    with np.errstate(invalid="ignore"):
        for reason, bad in tests.items():
            newly = keep & bad
            if newly.any():
                dropped[reason] += int(newly.sum())
            keep &= ~bad
    kept = array[keep].copy()
    # x2 > x1 and x2 > 0 (not outside) imply min(x2, width) > max(x1, 0): clipping keeps boxes non-empty.
    kept[:, [X1, X2]] = np.clip(kept[:, [X1, X2]], 0.0, width)
    kept[:, [Y1, Y2]] = np.clip(kept[:, [Y1, Y2]], 0.0, height)
    return kept, dropped


def apply_threshold(rows: np.ndarray, threshold: float) -> tuple[np.ndarray, int]:
    """Keep the rows with ``score >= threshold``; return them and how many were dropped."""
    keep = rows[:, SCORE] >= threshold
    return rows[keep], int((~keep).sum())


def box_centres(boxes: np.ndarray) -> np.ndarray:
    """Centres ``(N, 2)`` of boxes given as ``(N, >=4)`` rows ``x1, y1, x2, y2, ...``."""
    boxes = np.asarray(boxes, np.float64)
    if boxes.size == 0:
        return np.zeros((0, 2))
    return np.stack([(boxes[:, X1] + boxes[:, X2]) / 2, (boxes[:, Y1] + boxes[:, Y2]) / 2], axis=1)


def doh_targets(hand_rows: np.ndarray) -> np.ndarray:
    """Where the public 100DOH detector expects each hand's object, in pixels ``(N, 2)``:
    hand box centre + offset_mag * 10000 * (offset_dx, offset_dy)."""
    hand_rows = np.asarray(hand_rows, np.float64).reshape(-1, N_COLUMNS)
    step = hand_rows[:, OFFSET_MAG : OFFSET_MAG + 1] * OFFSET_SCALE
    return box_centres(hand_rows) + step * hand_rows[:, [OFFSET_DX, OFFSET_DY]]


def epic_targets(hand_boxes: np.ndarray, offsets: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
    """The EPIC-KITCHENS variant: the offset is a plain vector ``(dx, dy)`` from the hand centre
    in coordinates normalised to the image, so target = centre + (dx * width, dy * height).
    ``hand_boxes`` are in pixels of that image."""
    height, width = _check_hw(image_hw, "image_hw")
    offsets = np.asarray(offsets, np.float64).reshape(-1, 2)
    return box_centres(hand_boxes) + offsets * np.array([width, height])


def match_objects(targets: np.ndarray, contact_states: np.ndarray, object_boxes: np.ndarray) -> np.ndarray:
    """The public detector's hand-object matching, as indices into ``object_boxes``.

    A hand with ``contact_state > 0`` is matched to the object whose box centre is nearest (in
    squared Euclidean distance, first one on a tie) to its target (:func:`doh_targets` or
    :func:`epic_targets`); a hand without contact, or any hand when there are no objects,
    gets -1.
    """
    targets = np.asarray(targets, np.float64).reshape(-1, 2)
    contact_states = np.asarray(contact_states).reshape(-1)
    matched = np.full(len(targets), -1, np.int64)
    if len(object_boxes) == 0 or len(targets) == 0:
        return matched
    centres = box_centres(object_boxes)
    distances = ((targets[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
    nearest = distances.argmin(axis=1)
    in_contact = contact_states > 0
    matched[in_contact] = nearest[in_contact]
    return matched


def scale_factors(from_hw: tuple[int, int], to_hw: tuple[int, int]) -> tuple[float, float]:
    """``(sx, sy)`` that take x, y from an image of ``from_hw`` to one of ``to_hw`` (height, width)."""
    from_h, from_w = _check_hw(from_hw, "from_hw")
    to_h, to_w = _check_hw(to_hw, "to_hw")
    return to_w / from_w, to_h / from_h


def scale_boxes(boxes: np.ndarray, from_hw: tuple[int, int], to_hw: tuple[int, int]) -> np.ndarray:
    """Boxes ``(N, 4)`` ``x1, y1, x2, y2`` from an image of ``from_hw`` to one of ``to_hw``
    (the whole image is resized, not cropped, so each axis scales on its own)."""
    sx, sy = scale_factors(from_hw, to_hw)
    return np.asarray(boxes, np.float64).reshape(-1, 4) * np.array([sx, sy, sx, sy])


def scale_points(points: np.ndarray, from_hw: tuple[int, int], to_hw: tuple[int, int]) -> np.ndarray:
    """Points ``(N, 2)`` ``x, y`` from an image of ``from_hw`` to one of ``to_hw``."""
    sx, sy = scale_factors(from_hw, to_hw)
    return np.asarray(points, np.float64).reshape(-1, 2) * np.array([sx, sy])


def _box(values: np.ndarray) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in values)  # type: ignore[return-value]


def frame_hands(
    frame_index: int,
    hand_rows: object,
    object_rows: object,
    *,
    image_hw: tuple[int, int],
    frame_hw: tuple[int, int],
    hand_threshold: float = DEFAULT_THRESHOLD,
    object_threshold: float = DEFAULT_THRESHOLD,
    offset: Literal["doh", "epic"] = "doh",
    path: str | Path,
    frame: int | str | None = None,
) -> tuple[list[HandDetection], Counter]:
    """One frame of detections, from raw rows to :class:`HandDetection` in ingested-frame pixels.

    Rows are in pixels of the detector's image (``image_hw``). Steps: validate and clip
    (:func:`validate_rows`), threshold hands and objects, match each hand to an object in the
    detector's image (where its offset was predicted; ``offset="doh"`` uses
    :func:`doh_targets`, ``"epic"`` reads columns ``offset_dx, offset_dy`` as a normalised
    vector, :func:`epic_targets`), then scale boxes to ``frame_hw``. The Counter holds the
    dropped rows as ``hand_<reason>`` / ``object_<reason>``, thresholded ones as
    ``hand_below_threshold`` / ``object_below_threshold``. ``frame`` names the frame in error
    messages (default: ``frame_index``).
    """
    frame = frame_index if frame is None else frame
    hands, skipped = validate_rows(hand_rows, image_hw, kind="hand", path=path, frame=frame)
    objects, object_skipped = validate_rows(object_rows, image_hw, kind="object", path=path, frame=frame)
    skipped = Counter({f"hand_{k}": v for k, v in skipped.items()})
    skipped.update({f"object_{k}": v for k, v in object_skipped.items()})
    hands, n_low = apply_threshold(hands, hand_threshold)
    skipped["hand_below_threshold"] += n_low
    objects, n_low = apply_threshold(objects, object_threshold)
    skipped["object_below_threshold"] += n_low
    skipped = +skipped  # drop zero counts

    if offset == "doh":
        targets = doh_targets(hands)
    elif offset == "epic":
        targets = epic_targets(hands[:, : Y2 + 1], hands[:, [OFFSET_DX, OFFSET_DY]], image_hw)
    else:
        raise ValueError(f"offset must be 'doh' or 'epic', got {offset!r}")
    matched = match_objects(targets, hands[:, CONTACT], objects[:, : Y2 + 1])

    hand_boxes = scale_boxes(hands[:, : Y2 + 1], image_hw, frame_hw)
    object_boxes = scale_boxes(objects[:, : Y2 + 1], image_hw, frame_hw)
    result = []
    for row, box, match in zip(hands, hand_boxes, matched):
        result.append(HandDetection(
            frame_index=int(frame_index),
            side=int(row[SIDE]),
            box=_box(box),
            score=float(row[SCORE]),
            contact_state=int(row[CONTACT]),
            object_box=None if match < 0 else _box(object_boxes[match]),
            object_score=0.0 if match < 0 else float(objects[match, SCORE]),
        ))
    return result, skipped
