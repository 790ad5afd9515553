"""Import the EPIC-KITCHENS-100 precomputed hand-object detections (docs/detections.md, ``epic_hoa``).

:func:`import_clip` reads a clip's frames from the release's ``<video_id>.pkl`` files
(:func:`load_messages`), each frame a protobuf message decoded by :func:`decode_frame` with the
schema declared in code (:data:`SCHEMA`).
Design notes (the file format, the schema, why it is declared in code): docs/design.md,
section hrp_pipeline/detect/epic_hoa.py.
"""

from __future__ import annotations

import functools
import logging
import math
import pickle
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

from hrp_pipeline.config import FINITE_POSITIVE, SHARE, section
from hrp_pipeline.data import ClipStore
from hrp_pipeline.detect.base import ClipInfo, Detector, file_fingerprint
from hrp_pipeline.detect.doh import N_COLUMNS, DetectionInputError, frame_hands
from hrp_pipeline.detect.types import ClipDetections

log = logging.getLogger(__name__)

SUFFIX = ".pkl"
#: (height, width) of the frames the EPIC detections were computed on; hands are matched to
#: objects in these pixels, where the detector predicted its offsets.
EPIC_IMAGE_HW = (256, 456)
#: A frame time this close below a frame boundary counts as on it (floating-point slack).
_FRAME_EPS = 1e-6


@section
class EpicHoaConfig:
    path: str = ""  # the folder of <video_id>.pkl files, relative to the repo root or absolute
    video_fps: Annotated[float, FINITE_POSITIVE] = 50.0  # frame rate of the original videos (EPIC-100: 50 or 60)
    hand_threshold: Annotated[float, SHARE] = 0.5  # hands kept when score >= this (extracted down to 0.1)
    object_threshold: Annotated[float, SHARE] = 0.5  # objects kept when score >= this (extracted down to 0.01)


# --- the schema, declared in code ----------------------------------------------------------------
# types.proto as a FileDescriptorProto, field for field (numbers, types, labels and the nested
# enums as in the release; BBox's first field is named `left` here, `top_left_x` in one revision
# there: only numbers and types are on the wire). It goes into a private pool, so that it cannot
# clash with another `model.detections` that some other library registers in the default one.

_F = descriptor_pb2.FieldDescriptorProto
_PACKAGE = "model.detections"
#: message name -> its fields as (name, number, type, type name for messages and enums, repeated)
_FIELDS: dict[str, tuple[tuple[str, int, int, str, bool], ...]] = {
    "FloatVector": (("x", 1, _F.TYPE_FLOAT, "", False), ("y", 2, _F.TYPE_FLOAT, "", False)),
    "BBox": (("left", 1, _F.TYPE_FLOAT, "", False), ("top", 2, _F.TYPE_FLOAT, "", False),
             ("right", 3, _F.TYPE_FLOAT, "", False), ("bottom", 4, _F.TYPE_FLOAT, "", False)),
    "HandDetection": (("bbox", 1, _F.TYPE_MESSAGE, "BBox", False), ("score", 2, _F.TYPE_FLOAT, "", False),
                      ("state", 3, _F.TYPE_ENUM, "HandDetection.HandState", False),
                      ("object_offset", 4, _F.TYPE_MESSAGE, "FloatVector", False),
                      ("side", 5, _F.TYPE_ENUM, "HandDetection.HandSide", False)),
    "ObjectDetection": (("bbox", 1, _F.TYPE_MESSAGE, "BBox", False), ("score", 2, _F.TYPE_FLOAT, "", False)),
    "Detections": (("video_id", 1, _F.TYPE_STRING, "", False), ("frame_number", 2, _F.TYPE_INT32, "", False),
                   ("hands", 3, _F.TYPE_MESSAGE, "HandDetection", True),
                   ("objects", 4, _F.TYPE_MESSAGE, "ObjectDetection", True)),
}
#: enums nested in HandDetection: name -> value names, numbered from 0 (the 100DOH contact states
#: of :data:`~hrp_pipeline.detect.types.CONTACT_STATES`, and LEFT, RIGHT as there)
_HAND_ENUMS = {
    "HandState": ("NO_CONTACT", "SELF_CONTACT", "ANOTHER_PERSON", "PORTABLE_OBJECT", "STATIONARY_OBJECT"),
    "HandSide": ("LEFT", "RIGHT"),
}


def _message_proto(name: str, fields, enums: dict[str, tuple[str, ...]] | None = None
                   ) -> descriptor_pb2.DescriptorProto:
    message = descriptor_pb2.DescriptorProto(name=name)
    for field_name, number, kind, type_name, repeated in fields:
        field = message.field.add(name=field_name, number=number, type=kind,
                                  label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
        if type_name:  # set only for messages and enums (an empty type_name counts as set)
            field.type_name = f".{_PACKAGE}.{type_name}"
    for enum_name, values in (enums or {}).items():
        enum = message.enum_type.add(name=enum_name)
        for number, value_name in enumerate(values):
            enum.value.add(name=value_name, number=number)
    return message


def _schema() -> descriptor_pb2.FileDescriptorProto:
    return descriptor_pb2.FileDescriptorProto(
        name="epic_kitchens/hoa/types.proto", package=_PACKAGE, syntax="proto3",
        message_type=[_message_proto(name, fields, _HAND_ENUMS if name == "HandDetection" else None)
                      for name, fields in _FIELDS.items()])


#: The release's ``types.proto``, declared in code.
SCHEMA = _schema()
#: A view of the same ``Detections`` with only ``frame_number`` declared: the rest of a message
#: is kept as unknown fields, unchecked, so finding a message's frame costs little and works
#: for a message whose hands or objects are damaged (that frame then counts as corrupt, not missing).
_FRAME_NUMBER_ONLY = descriptor_pb2.FileDescriptorProto(
    name="hrp_pipeline/epic_hoa_frame_number.proto", package="hrp_pipeline.epic_hoa", syntax="proto3",
    message_type=[_message_proto("FrameNumberOnly", (("frame_number", 2, _F.TYPE_INT32, "", False),))])

_POOL = descriptor_pool.DescriptorPool()
_POOL.AddSerializedFile(SCHEMA.SerializeToString())
_POOL.AddSerializedFile(_FRAME_NUMBER_ONLY.SerializeToString())


def _message_class(full_name: str):
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(full_name))


#: The runtime message class of the per-frame message (``Detections().SerializeToString()``
#: writes what the release holds).
Detections = _message_class(f"{_PACKAGE}.Detections")
_FrameNumberOnly = _message_class("hrp_pipeline.epic_hoa.FrameNumberOnly")

#: What a message that does not parse raises: DecodeError; the pure-Python runtime raises
#: UnicodeDecodeError for a string that is not UTF-8 (upb reports that as a DecodeError too).
_PARSE_ERRORS = (DecodeError, UnicodeDecodeError)


class ProtobufDecodeError(ValueError):
    """Bytes that are not a valid encoding of the expected message."""


def _parse(cls, data: bytes):
    try:
        return cls.FromString(data)
    except _PARSE_ERRORS as err:
        raise ProtobufDecodeError(f"{type(err).__name__}: {err}") from err


@dataclass(frozen=True)
class EpicFrame:
    """One decoded message, as 100DOH-style rows in normalised coordinates:
    ``[left, top, right, bottom, score, state, 0, offset_x, offset_y, side]`` for hands (the
    offset is EPIC's plain normalised vector, not 100DOH's magnitude and direction) and
    ``[left, top, right, bottom, score, 0, ...]`` for objects."""

    video_id: str
    frame_number: int
    hand_rows: np.ndarray
    object_rows: np.ndarray


def _hand_row(hand) -> tuple[float, ...]:
    box, offset = hand.bbox, hand.object_offset
    return (box.left, box.top, box.right, box.bottom, hand.score, hand.state, 0.0, offset.x, offset.y, hand.side)


def _object_row(detection) -> tuple[float, ...]:
    box = detection.bbox
    return (box.left, box.top, box.right, box.bottom, detection.score)


def decode_frame(data: bytes) -> EpicFrame:
    """Decode one serialized ``Detections`` message (raises :class:`ProtobufDecodeError`).

    Proto3 rules apply: absent fields read as 0, "" or empty; unknown fields, and a known field
    number with another wire type (which protobuf counts as unknown), are kept aside and not
    read; a singular field given twice keeps the last value, a submessage given twice merges. The
    enums are open: a state or side outside the schema's values stays the integer it was, and
    :func:`hrp_pipeline.detect.doh.validate_rows` drops that row (counted by :func:`import_clip`
    as ``hand_bad_contact_state``, ``hand_bad_side``).
    """
    message = _parse(Detections, data)
    hand_rows = np.array([_hand_row(h) for h in message.hands], np.float64).reshape(-1, N_COLUMNS)
    object_rows = np.zeros((len(message.objects), N_COLUMNS), np.float64)
    if len(object_rows):
        object_rows[:, :5] = [_object_row(o) for o in message.objects]
    return EpicFrame(video_id=message.video_id, frame_number=message.frame_number,
                     hand_rows=hand_rows, object_rows=object_rows)


def _frame_number_of(data: bytes) -> int | None:
    """Field 2 of a message without decoding the rest; None when the bytes do not parse."""
    try:
        return _parse(_FrameNumberOnly, data).frame_number
    except ProtobufDecodeError:
        return None


# --- the pickle ----------------------------------------------------------------------------------

class _NoGlobalsUnpickler(pickle.Unpickler):
    """An unpickler that can build only plain containers and scalars.

    Unpickling runs code through the globals a pickle names (any importable callable can be
    called with pickle-supplied arguments). A list of ``bytes`` needs no global at all (pickle
    protocol 3 and later store bytes directly), so every global is refused: a detection file can
    never execute code here. (Protocols 0-2 store bytes through ``_codecs.encode``, and such
    files are refused too; re-pickle them with a current Python.)
    """

    def find_class(self, module: str, name: str):  # noqa: D401 - pickle's hook
        raise pickle.UnpicklingError(f"refusing to load global {module}.{name}: a detection file must hold "
                                     "only a list of bytes")


class _VideoDetections:
    """The messages of one file, with a frame_number -> position index built on first need."""

    def __init__(self, messages: tuple[bytes, ...]) -> None:
        self.messages = messages
        self._index: dict[int, int] | None = None

    def position_of(self, frame_number: int) -> int | None:
        if self._index is None:
            index: dict[int, int] = {}
            for position, data in enumerate(self.messages):
                number = _frame_number_of(data)
                if number is not None:
                    index.setdefault(number, position)
            self._index = index
        return self._index.get(frame_number)


def load_messages(path: str | Path) -> tuple[bytes, ...]:
    """The serialized messages of a detection file (a pickle of a list of bytes), loaded
    without executing any code; anything else raises :class:`DetectionInputError`."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            value = _NoGlobalsUnpickler(f).load()
    except Exception as err:  # noqa: BLE001 - malformed pickles fail in many ways; all mean "bad file"
        raise DetectionInputError(path, f"not a pickle of a list of bytes ({type(err).__name__}: {err})") from err
    if not isinstance(value, (list, tuple)):
        raise DetectionInputError(path, f"expected a pickled list of bytes, got {type(value).__name__}")
    for position, item in enumerate(value):
        if not isinstance(item, (bytes, bytearray)):
            raise DetectionInputError(path, f"expected a pickled list of bytes, item {position} is "
                                      f"{type(item).__name__}")
    return tuple(bytes(item) for item in value)


@functools.lru_cache(maxsize=4)
def _load_cached(path: str, mtime_ns: int, size: int) -> _VideoDetections:
    # Keyed by the file's identity: many clips share one video file, read it once.
    return _VideoDetections(load_messages(path))


def _video_detections(path: Path) -> _VideoDetections:
    stat = path.stat()
    return _load_cached(str(path), stat.st_mtime_ns, stat.st_size)


# --- files and clips -----------------------------------------------------------------------------

def _check_video_id(video_id: str) -> None:
    if not video_id or "/" in video_id or "\\" in video_id or video_id in (".", ".."):
        raise ValueError(f"video id {video_id!r} cannot name a file under the detections folder")


def candidate_files(folder: str | Path, video_id: str) -> list[Path]:
    """Where ``<video_id>.pkl`` may lie, in the order they are tried: ``<folder>/``, then the
    EPIC download layout ``<folder>/<participant>/hand-objects/`` and ``<folder>/<participant>/``
    (participant = the id before the first ``_``, e.g. ``P01`` for ``P01_101``)."""
    _check_video_id(video_id)
    folder = Path(folder)
    name = video_id + SUFFIX
    participant = video_id.split("_")[0]
    return [folder / name, folder / participant / "hand-objects" / name, folder / participant / name]


def detection_file(folder: str | Path, video_id: str) -> Path | None:
    """The detection file of ``video_id`` (the first of :func:`candidate_files` that exists)."""
    return next((p for p in candidate_files(folder, video_id) if p.is_file()), None)


def clip_files(folder: str | Path, video_id: str) -> list[Path]:
    """The files that feed a clip of ``video_id`` and exist (for the cache key)."""
    path = detection_file(folder, video_id)
    return [] if path is None else [path]


def video_frame_number(start_sec: float, t: int, fps: float, video_fps: float) -> int:
    """The 1-based frame of the original video shown at ingested frame ``t`` of a clip:
    ``floor((start_sec + t / fps) * video_fps) + 1`` (a time within 1e-6 frames below a
    boundary counts as on it: (0.1 + 4 / 1) * 50 is 204.99999999999997 in floating point, and
    the frame is 206, not 205)."""
    return math.floor((start_sec + t / fps) * video_fps + _FRAME_EPS) + 1


def import_clip(
    folder: Path,
    video_id: str,
    start_sec: float,
    fps: float,
    n_frames: int,
    frame_hw: tuple[int, int],
    config: EpicHoaConfig,
    *,
    clip_id: str | None = None,
) -> ClipDetections:
    """The detections of a clip of EPIC video ``video_id``: ingested frame ``t`` (time
    ``start_sec + t / fps``) takes the message of video frame :func:`video_frame_number`.

    Hands and objects are thresholded, matched in the detector's 456 x 256 pixels and scaled to
    ``frame_hw = (height, width)``. ``skipped`` counts: ``no_detection_file`` (no file: a clip
    without detections), ``missing_frame`` (no message for that frame: no detections),
    ``corrupt_message`` (a message that does not decode: frame skipped, logged as a warning) and
    the rows dropped per frame (see :func:`hrp_pipeline.detect.doh.frame_hands`).
    ``clip_id`` names the result (default: ``video_id``). Raises :class:`DetectionInputError`
    for a file that is not a pickle of a list of bytes, or a message of another video.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    if n_frames < 0:
        raise ValueError(f"n_frames must be >= 0, got {n_frames}")
    frame_hw = (int(frame_hw[0]), int(frame_hw[1]))
    result = ClipDetections(clip_id=video_id if clip_id is None else clip_id)
    path = detection_file(folder, video_id)
    if path is None:
        result.skipped["no_detection_file"] = 1
        return result
    video = _video_detections(path)
    scale = np.array([EPIC_IMAGE_HW[1], EPIC_IMAGE_HW[0]] * 2, np.float64)
    for t in range(n_frames):
        number = video_frame_number(start_sec, t, fps, config.video_fps)
        where = f"{number} of the video (clip frame {t})"
        frame = _pick(video, number, path, where, result.skipped)
        if frame is None:
            continue
        if frame.video_id != video_id:
            raise DetectionInputError(path, f"the message is for video {frame.video_id!r}, the file for "
                                      f"video {video_id!r}", where)
        hand_rows, object_rows = frame.hand_rows.copy(), frame.object_rows.copy()
        hand_rows[:, :4] *= scale  # normalised -> the detector's pixels; the offset stays normalised
        object_rows[:, :4] *= scale
        hands, skipped = frame_hands(
            t, hand_rows, object_rows, image_hw=EPIC_IMAGE_HW, frame_hw=frame_hw,
            hand_threshold=config.hand_threshold, object_threshold=config.object_threshold,
            offset="epic", path=path, frame=where)
        result.hands.extend(hands)
        result.skipped.update(skipped)
    return result


def _pick(video: _VideoDetections, number: int, path: Path, where: str, skipped: Counter) -> EpicFrame | None:
    """The decoded message of video frame ``number``: the file's frame order puts it at
    position ``number - 1``; a file with gaps or another order is looked up by frame_number."""
    position = number - 1
    if 0 <= position < len(video.messages):
        try:
            frame = decode_frame(video.messages[position])
        except ProtobufDecodeError as err:
            log.warning("%s, frame %s: skipping a message that does not decode (%s)", path, where, err)
            skipped["corrupt_message"] += 1
            return None
        if frame.frame_number == number:
            return frame
    position = video.position_of(number)
    if position is None:
        skipped["missing_frame"] += 1
        return None
    try:
        return decode_frame(video.messages[position])
    except ProtobufDecodeError as err:
        log.warning("%s, frame %s: skipping a message that does not decode (%s)", path, where, err)
        skipped["corrupt_message"] += 1
        return None


class EpicHoaDetector(Detector):
    """Imports EPIC-KITCHENS-100 hand-object detections, one pickle per video."""

    name = "epic_hoa"

    def __init__(self, config: EpicHoaConfig, folder: Path) -> None:
        super().__init__(config)
        self.folder = folder

    @staticmethod
    def video_id(clip: ClipInfo) -> str:
        if clip.video_path is None:
            raise DetectionInputError(
                f"clip {clip.clip_id} has no video: epic_hoa needs clips ingested from EPIC-KITCHENS videos")
        return Path(clip.video_path).stem

    def cache_config(self) -> dict:
        return {k: getattr(self.config, k) for k in ("video_fps", "hand_threshold", "object_threshold")}

    def input_fingerprint(self, clip: ClipInfo) -> dict:
        return file_fingerprint(clip_files(self.folder, self.video_id(clip)))

    def detect(self, clip: ClipInfo, store: ClipStore) -> ClipDetections:
        return import_clip(self.folder, self.video_id(clip), clip.start_sec, clip.fps, clip.n_frames,
                           clip.frame_hw, self.config, clip_id=clip.clip_id)
