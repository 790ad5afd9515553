"""Import the outputs of the public 100DOH hand-object detector, saved as one ``.npz`` per clip.

Layout (described for users in ``docs/detections.md``)::

    <folder>/<clip_id>.npz          # required for a clip to have detections
        hand_dets_<frame>   N x 10 float  [x1, y1, x2, y2, score, contact_state,
        obj_dets_<frame>    M x 10 float   offset_mag, offset_dx, offset_dy, lr]
        image_size          optional [height, width] of the images the detector saw
    <folder>/<clip_id>.wrist.npz    # optional, from a hand-pose model
        left_<frame>, right_<frame>  (21, 2) or (21, 3): x, y[, score]; joint 0 = the wrist

``<frame>`` is the index of the ingested frame within the clip (0-based); a missing key means no
detections in that frame. A ``/`` in a clip id is a subfolder: clip ``kitchen/a.mp4`` reads
``<folder>/kitchen/a.mp4.npz``. Coordinates are pixels of ``image_size`` (default: the ingested
frame size) and are scaled to the ingested frame.
"""

from __future__ import annotations

import os
import re
from collections import Counter
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import numpy as np

from hrp_pipeline.config import SHARE, section
from hrp_pipeline.data import ClipStore
from hrp_pipeline.detect.base import ClipInfo, Detector, file_fingerprint
from hrp_pipeline.detect.doh import DetectionInputError, frame_hands, scale_points
from hrp_pipeline.detect.types import LEFT, RIGHT, ClipDetections, HandDetection

SUFFIX = ".npz"
WRIST_SUFFIX = ".wrist.npz"
IMAGE_SIZE_KEY = "image_size"
_DETS_KEY = re.compile(r"(hand_dets|obj_dets)_(\d+)")
_WRIST_KEY = re.compile(r"(left|right)_(\d+)")
_SIDES = {"left": LEFT, "right": RIGHT}
N_JOINTS = 21  # OpenPose / MediaPipe / FrankMocap hand keypoints; joint 0 is the wrist


@section
class DohArraysConfig:
    path: str = ""  # the folder of <clip_id>.npz files, relative to the repo root or absolute
    hand_threshold: Annotated[float, SHARE] = 0.5  # hands kept when score >= this
    object_threshold: Annotated[float, SHARE] = 0.5  # objects kept (and matched) when score >= this


def _relative(clip_id: str) -> Path:
    parts = clip_id.split("/")
    if not clip_id or any(part in ("", ".", "..") for part in parts) or "\\" in clip_id:
        raise ValueError(f"clip id {clip_id!r} cannot name a file under the detections folder")
    return Path(*parts)


def detection_file(folder: str | Path, clip_id: str) -> Path:
    """``<folder>/<clip_id>.npz`` (the suffix is appended, so ids with dots keep them)."""
    relative = _relative(clip_id)
    return Path(folder) / relative.parent / (relative.name + SUFFIX)


def wrist_file(folder: str | Path, clip_id: str) -> Path:
    """``<folder>/<clip_id>.wrist.npz``, the optional side file of wrist keypoints."""
    relative = _relative(clip_id)
    return Path(folder) / relative.parent / (relative.name + WRIST_SUFFIX)


def clip_files(folder: str | Path, clip_id: str) -> list[Path]:
    """The files that feed ``clip_id`` and exist (for the cache key): the npz, then the wrist file."""
    return [p for p in (detection_file(folder, clip_id), wrist_file(folder, clip_id)) if p.is_file()]


def orphan_files(folder: str | Path, clip_ids: Iterable[str]) -> list[Path]:
    """The ``.npz`` files under ``folder`` that belong to none of ``clip_ids`` (sorted)."""
    folder = Path(folder)
    expected = set()
    for clip_id in clip_ids:
        expected.add(detection_file(folder, clip_id))
        expected.add(wrist_file(folder, clip_id))
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.rglob(f"*{SUFFIX}") if p.is_file() and p not in expected)


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an npz file (no pickles); anything unreadable is a DetectionInputError."""
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 - see below
        raise DetectionInputError(path, f"not a readable npz file ({type(err).__name__}: {err})") from err
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise DetectionInputError(path, "expected an npz archive (np.savez), got a single .npy array")
    try:
        with data:
            return {key: data[key] for key in data.files}
    # A damaged archive fails in many ways (BadZipFile, zlib.error, a CRC mismatch, even a
    # SyntaxError or TokenError from parsing a garbled array header): all mean "corrupt file".
    except Exception as err:  # noqa: BLE001
        raise DetectionInputError(path, f"corrupt npz file ({type(err).__name__}: {err})") from err


def _frame_of(match: re.Match, key: str, path: Path, n_frames: int) -> int:
    frame = int(match.group(2))
    if frame >= n_frames:
        raise DetectionInputError(path, f"key {key!r} is beyond the clip: the clip has {n_frames} frames "
                                  f"(frames are 0-based indices of the ingested frames)", frame)
    return frame


def _image_hw(value: np.ndarray, path: Path) -> tuple[float, float]:
    value = np.asarray(value)
    if (value.dtype.kind not in "iuf" or value.shape != (2,) or not np.isfinite(value).all()
            or not (value > 0).all()):
        raise DetectionInputError(path, f"{IMAGE_SIZE_KEY} must be [height, width] > 0, got {value.tolist()!r}")
    return float(value[0]), float(value[1])


def _split_detections(arrays: dict[str, np.ndarray], path: Path, n_frames: int):
    hands: dict[int, np.ndarray] = {}
    objects: dict[int, np.ndarray] = {}
    for key, value in arrays.items():
        if key == IMAGE_SIZE_KEY:
            continue
        match = _DETS_KEY.fullmatch(key)
        if match is None:
            raise DetectionInputError(path, f"unexpected key {key!r} (expected hand_dets_<frame>, "
                                      f"obj_dets_<frame> or {IMAGE_SIZE_KEY})")
        frame = _frame_of(match, key, path, n_frames)
        target = hands if match.group(1) == "hand_dets" else objects
        if frame in target:
            raise DetectionInputError(path, f"two keys for {match.group(1)} of this frame", frame)
        target[frame] = value
    return hands, objects


def nearest_box(boxes: np.ndarray, point: np.ndarray) -> int:
    """Index of the box ``(N, 4)`` that contains ``point`` or is nearest to it (distance to the
    box edge; ties, e.g. several boxes containing the point, go to the nearest centre)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    x, y = (float(v) for v in point)
    dx = np.maximum.reduce([boxes[:, 0] - x, np.zeros(len(boxes)), x - boxes[:, 2]])
    dy = np.maximum.reduce([boxes[:, 1] - y, np.zeros(len(boxes)), y - boxes[:, 3]])
    to_edge = dx**2 + dy**2
    to_centre = ((boxes[:, 0] + boxes[:, 2]) / 2 - x) ** 2 + ((boxes[:, 1] + boxes[:, 3]) / 2 - y) ** 2
    return int(np.lexsort((to_centre, to_edge))[0])


def _read_wrists(
    path: Path, n_frames: int, image_hw, frame_hw, skipped: Counter
) -> dict[tuple[int, int], tuple[float, float]]:
    """(frame, side) -> wrist (x, y) in ingested-frame pixels, from the wrist side file."""
    height, width = frame_hw
    wrists = {}
    for key, value in read_npz(path).items():
        match = _WRIST_KEY.fullmatch(key)
        if match is None:
            raise DetectionInputError(path, f"unexpected key {key!r} (expected left_<frame> or right_<frame>)")
        frame = _frame_of(match, key, path, n_frames)
        value = np.asarray(value)
        if value.dtype.kind not in "iuf" or value.shape not in ((N_JOINTS, 2), (N_JOINTS, 3)):
            raise DetectionInputError(
                path, f"key {key!r} must be a ({N_JOINTS}, 2) or ({N_JOINTS}, 3) numeric array of "
                f"x, y[, score] with joint 0 = wrist, got {value.dtype} {value.shape}", frame)
        wrist = value[0].astype(np.float64)
        if not np.isfinite(wrist).all() or (len(wrist) == 3 and wrist[2] <= 0):
            skipped["wrist_invalid"] += 1  # OpenPose writes (0, 0, 0) for a joint it did not find
            continue
        x, y = scale_points(wrist[:2], image_hw, frame_hw)[0]
        if not (0 <= x <= width and 0 <= y <= height):
            skipped["wrist_outside_frame"] += 1
            continue
        wrists[(frame, _SIDES[match.group(1)])] = (float(x), float(y))
    return wrists


def _attach_wrists(hands: list[HandDetection], wrists, skipped: Counter) -> list[HandDetection]:
    hands = list(hands)
    for (frame, side), xy in sorted(wrists.items()):
        candidates = [i for i, h in enumerate(hands) if h.frame_index == frame and h.side == side]
        if not candidates:
            skipped["wrist_without_hand"] += 1
            continue
        best = candidates[nearest_box(np.array([hands[i].box for i in candidates]), np.array(xy))]
        hands[best] = replace(hands[best], wrist_xy=xy)
    return hands


def import_clip(
    folder: Path,
    clip_id: str,
    n_frames: int,
    frame_hw: tuple[int, int],
    config: DohArraysConfig,
) -> ClipDetections:
    """The detections of one clip from ``<folder>/<clip_id>.npz`` (and its wrist file, if any).

    ``n_frames`` and ``frame_hw = (height, width)`` describe the ingested clip. Rows dropped by
    validation or the thresholds, and wrists that could not be used, are counted in
    ``skipped``; a clip without an npz file has no detections (``skipped['no_detection_file']``).
    Raises :class:`DetectionInputError` for a corrupt file, an unknown key, a frame beyond the
    clip, or an array of the wrong shape.
    """
    folder = Path(folder)
    path = detection_file(folder, clip_id)
    if not path.is_file():
        result = ClipDetections(clip_id=clip_id)
        result.skipped["no_detection_file"] = 1
        return result
    return clip_from_arrays(read_npz(path), path, clip_id, n_frames, frame_hw, config,
                            wrist_file(folder, clip_id))


def clip_from_arrays(
    arrays: dict[str, np.ndarray],
    path: Path,
    clip_id: str,
    n_frames: int,
    frame_hw: tuple[int, int],
    config: DohArraysConfig,
    wrists_path: Path | None = None,
) -> ClipDetections:
    """The detections of one clip from the arrays of its npz file (the layout above).

    The one conversion from 100DOH arrays to detections: the importer calls it on the arrays it
    read from ``path``, the ``doh`` detector on the arrays it computed (``path`` then names the
    file they were or would be saved to, for error messages). A ``wrists_path`` that exists
    gives the hands their wrists.
    """
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    frame_hw = (int(frame_hw[0]), int(frame_hw[1]))
    result = ClipDetections(clip_id=clip_id)
    image_hw = _image_hw(arrays[IMAGE_SIZE_KEY], path) if IMAGE_SIZE_KEY in arrays else frame_hw
    hand_rows, object_rows = _split_detections(arrays, path, n_frames)
    empty = np.zeros((0, 10))
    for frame in sorted(set(hand_rows) | set(object_rows)):
        hands, skipped = frame_hands(
            frame, hand_rows.get(frame, empty), object_rows.get(frame, empty),
            image_hw=image_hw, frame_hw=frame_hw, hand_threshold=config.hand_threshold,
            object_threshold=config.object_threshold, offset="doh", path=path)
        result.hands.extend(hands)
        result.skipped.update(skipped)
    if wrists_path is not None and wrists_path.is_file():
        wrists = _read_wrists(wrists_path, n_frames, image_hw, frame_hw, result.skipped)
        result.hands = _attach_wrists(result.hands, wrists, result.skipped)
    return result


def frame_arrays(per_frame: list[tuple[np.ndarray, np.ndarray]], image_hw: tuple[int, int]) -> dict[str, np.ndarray]:
    """The npz layout for per-frame ``(hand_dets, obj_dets)``: a frame's key only where it has
    rows (a missing key means no detections), plus ``image_size``."""
    arrays: dict[str, np.ndarray] = {IMAGE_SIZE_KEY: np.asarray(image_hw, np.int64)}
    for frame, (hand_dets, obj_dets) in enumerate(per_frame):
        for name, rows in (("hand_dets", hand_dets), ("obj_dets", obj_dets)):
            if len(rows):
                arrays[f"{name}_{frame}"] = np.asarray(rows, np.float32)
    return arrays


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically (temp file, then rename), folders made as needed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as handle:
        np.savez_compressed(handle, **arrays)
    os.replace(tmp, path)


class DohArraysDetector(Detector):
    """Imports the public 100DOH detector's per-frame arrays (see docs/detections.md)."""

    name = "doh_arrays"

    def __init__(self, config: DohArraysConfig, folder: Path) -> None:
        super().__init__(config)
        self.folder = folder

    def cache_config(self) -> dict:
        return {"hand_threshold": self.config.hand_threshold, "object_threshold": self.config.object_threshold}

    def input_fingerprint(self, clip: ClipInfo) -> dict:
        return file_fingerprint(clip_files(self.folder, clip.clip_id))

    def check_inputs(self, clips: list[ClipInfo]) -> list[str]:
        if not self.folder.is_dir():
            raise DetectionInputError(f"detect.doh_arrays.path {self.folder} is not a folder (of <clip_id>.npz files)")
        without = [c.clip_id for c in clips if not detection_file(self.folder, c.clip_id).is_file()]
        if clips and len(without) == len(clips):
            example = detection_file(self.folder, clips[0].clip_id)
            raise DetectionInputError(f"no ingested clip has a detection file in {self.folder} (clip {clips[0].clip_id} "
                                      f"would be {example}): wrong folder, or detections of other clips?")
        warnings = [f"{len(without)} of {len(clips)} clips have no detection file in {self.folder} (no detections "
                    f"for them), e.g. {without[0]}"] if without else []
        orphans = orphan_files(self.folder, [c.clip_id for c in clips])
        if orphans:
            names = ", ".join(str(p.relative_to(self.folder)) for p in orphans[:5])
            warnings.append(f"{len(orphans)} detection file(s) in {self.folder} match no ingested clip (ignored): {names}")
        return warnings

    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        return import_clip(self.folder, clip.clip_id, clip.n_frames, clip.frame_hw, self.config)
