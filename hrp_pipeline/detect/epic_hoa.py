"""Import the EPIC-KITCHENS-100 precomputed hand-object detections (REFERENCE.md section 3).

The public release (epic-kitchens-100-hand-object-bboxes) has one file per video,
``<video_id>.pkl``: a pickle holding a list of ``bytes``, each one serialized protobuf message
per frame of the original video, in frame order. Its schema (``types.proto``, package
``model.detections``, proto3; the message is called ``Detections`` there and
``FrameDetections`` in the library's Python wrapper)::

    message FloatVector     { float x = 1; float y = 2; }
    message BBox            { float left = 1; float top = 2; float right = 3; float bottom = 4; }
    message HandDetection   { BBox bbox = 1; float score = 2; HandState state = 3;
                              FloatVector object_offset = 4; HandSide side = 5; }
    message ObjectDetection { BBox bbox = 1; float score = 2; }
    message Detections      { string video_id = 1; int32 frame_number = 2;
                              repeated HandDetection hands = 3; repeated ObjectDetection objects = 4; }

Enums are varints (state 0..4 as the 100DOH contact states, side 0 left, 1 right). Boxes and
the offset are normalised to [0, 1] of the 456 x 256 frames the detector saw; frame numbers are
1-based frames of the original video. Neither the EPIC library nor protobuf is needed: this
module carries a small decoder of the protobuf wire format (:func:`iter_fields`,
:func:`decode_message`).
"""

from __future__ import annotations

import functools
import logging
import math
import pickle
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hrp_pipeline.detect.doh import N_COLUMNS, DetectionInputError, frame_hands
from hrp_pipeline.detect.types import ClipDetections

log = logging.getLogger(__name__)

SUFFIX = ".pkl"
#: (height, width) of the frames the EPIC detections were computed on; hands are matched to
#: objects in these pixels, where the detector predicted its offsets.
EPIC_IMAGE_HW = (256, 456)
#: A frame time this close below a frame boundary counts as on it (floating-point slack).
_FRAME_EPS = 1e-6


@dataclass(frozen=True)
class EpicHoaConfig:
    path: str = ""  # the folder of <video_id>.pkl files, relative to the repo root or absolute
    video_fps: float = 50.0  # frame rate of the original videos (EPIC-100: 50 or 60)
    hand_threshold: float = 0.5  # hands kept when score >= this (extracted down to 0.1)
    object_threshold: float = 0.5  # objects kept when score >= this (extracted down to 0.01)

    def __post_init__(self) -> None:
        if not isinstance(self.path, str):
            raise ValueError(f"path must be a string, got {self.path!r}")
        if isinstance(self.video_fps, bool) or not isinstance(self.video_fps, (int, float)) \
                or not (math.isfinite(self.video_fps) and self.video_fps > 0):
            raise ValueError(f"video_fps must be a positive number, got {self.video_fps!r}")
        for name in ("hand_threshold", "object_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")


# --- protobuf wire format ------------------------------------------------------------------------
# A message is a sequence of fields, each a varint key (field_number << 3 | wire_type) and a
# value: wire type 0 a varint, 1 eight little-endian bytes, 2 a varint length and that many bytes
# (strings, bytes, submessages, packed arrays), 5 four little-endian bytes (float, fixed32).
# Types 3 and 4 (groups) are proto2-only and refused. A field may appear several times: for a
# repeated field each occurrence is one element; for a singular scalar the last one wins; for a
# singular submessage the occurrences merge, which is the same as decoding their concatenation.

VARINT, FIXED64, LENGTH_DELIMITED, FIXED32 = 0, 1, 2, 5


class ProtobufDecodeError(ValueError):
    """Bytes that are not a valid encoding of the expected message."""


def read_varint(data: bytes, pos: int) -> tuple[int, int]:
    """The unsigned varint at ``data[pos:]`` (7 bits a byte, least significant group first, high
    bit set on all bytes but the last; at most 10 bytes) and the position after it."""
    result = 0
    for i in range(10):
        if pos >= len(data):
            raise ProtobufDecodeError("truncated varint")
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << (7 * i)
        if not byte & 0x80:
            return result, pos
    raise ProtobufDecodeError("varint longer than 10 bytes")


def iter_fields(data: bytes) -> Iterator[tuple[int, int, int | bytes]]:
    """``(field_number, wire_type, value)`` for each field of an encoded message, in order.

    ``value`` is an ``int`` for varints and the raw ``bytes`` otherwise (8 for fixed64, 4 for
    fixed32, the payload for length-delimited fields).
    """
    pos, end = 0, len(data)
    while pos < end:
        key, pos = read_varint(data, pos)
        number, wire = key >> 3, key & 7
        if number == 0:
            raise ProtobufDecodeError("field number 0")
        if wire == VARINT:
            value, pos = read_varint(data, pos)
        elif wire in (FIXED64, FIXED32, LENGTH_DELIMITED):
            if wire == LENGTH_DELIMITED:
                size, pos = read_varint(data, pos)
            else:
                size = 8 if wire == FIXED64 else 4
            if pos + size > end:
                raise ProtobufDecodeError(f"field {number} runs past the end of the message")
            value, pos = bytes(data[pos : pos + size]), pos + size
        else:
            raise ProtobufDecodeError(f"field {number} has unsupported wire type {wire}")
        yield number, wire, value


FLOAT, INT32, INT64, ENUM, STRING = "float", "int32", "int64", "enum", "string"
_WIRE_OF = {FLOAT: FIXED32, INT32: VARINT, INT64: VARINT, ENUM: VARINT, STRING: LENGTH_DELIMITED}
_DEFAULT = {FLOAT: 0.0, INT32: 0, INT64: 0, ENUM: 0, STRING: ""}

#: A schema maps field number -> (name, type, repeated); a type is a scalar name or a schema.
Schema = dict[int, tuple[str, "str | Schema", bool]]


def _signed(value: int, bits: int) -> int:
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >> (bits - 1) else value


def _scalar(kind: str, value: int | bytes):
    if kind == FLOAT:
        return struct.unpack("<f", value)[0]
    if kind in (INT32, ENUM):  # negative int32/enum values are sign-extended to 10-byte varints
        return _signed(value, 32)
    if kind == INT64:
        return _signed(value, 64)
    try:
        return value.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ProtobufDecodeError(f"string field is not UTF-8: {err}") from err


def decode_message(data: bytes, schema: Schema) -> dict:
    """Decode ``data`` by ``schema`` into a dict holding every field of the schema (proto3
    defaults for absent ones: 0, "", [] or a submessage of defaults); unknown fields are
    skipped. A known field with the wrong wire type raises :class:`ProtobufDecodeError`."""
    values: dict = {}
    for number, wire, value in iter_fields(data):
        if number not in schema:
            continue  # unknown field (e.g. from a newer schema): skipped
        name, kind, repeated = schema[number]
        expected = LENGTH_DELIMITED if isinstance(kind, dict) else _WIRE_OF[kind]
        if wire != expected:
            raise ProtobufDecodeError(f"field {name} ({number}) has wire type {wire}, expected {expected}")
        if isinstance(kind, dict):
            if repeated:
                values.setdefault(name, []).append(decode_message(value, kind))
            else:
                values[name] = values.get(name, b"") + value  # merge: decoded below
        elif repeated:
            values.setdefault(name, []).append(_scalar(kind, value))
        else:
            values[name] = _scalar(kind, value)
    for name, kind, repeated in schema.values():
        if repeated:
            values.setdefault(name, [])
        elif isinstance(kind, dict):
            values[name] = decode_message(values.get(name, b""), kind)
        else:
            values.setdefault(name, _DEFAULT[kind])
    return values


FLOAT_VECTOR: Schema = {1: ("x", FLOAT, False), 2: ("y", FLOAT, False)}
BBOX: Schema = {1: ("left", FLOAT, False), 2: ("top", FLOAT, False), 3: ("right", FLOAT, False),
                4: ("bottom", FLOAT, False)}
HAND_DETECTION: Schema = {1: ("bbox", BBOX, False), 2: ("score", FLOAT, False), 3: ("state", ENUM, False),
                          4: ("object_offset", FLOAT_VECTOR, False), 5: ("side", ENUM, False)}
OBJECT_DETECTION: Schema = {1: ("bbox", BBOX, False), 2: ("score", FLOAT, False)}
FRAME_DETECTIONS: Schema = {1: ("video_id", STRING, False), 2: ("frame_number", INT32, False),
                            3: ("hands", HAND_DETECTION, True), 4: ("objects", OBJECT_DETECTION, True)}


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


def _box(bbox: dict) -> list[float]:
    return [bbox["left"], bbox["top"], bbox["right"], bbox["bottom"]]


def decode_frame(data: bytes) -> EpicFrame:
    """Decode one serialized ``Detections`` message (raises :class:`ProtobufDecodeError`)."""
    message = decode_message(data, FRAME_DETECTIONS)
    hands = [_box(h["bbox"]) + [h["score"], h["state"], 0.0, h["object_offset"]["x"], h["object_offset"]["y"],
                                h["side"]] for h in message["hands"]]
    objects = [_box(o["bbox"]) + [o["score"]] + [0.0] * (N_COLUMNS - 5) for o in message["objects"]]
    return EpicFrame(
        video_id=message["video_id"],
        frame_number=message["frame_number"],
        hand_rows=np.array(hands, np.float64).reshape(-1, N_COLUMNS),
        object_rows=np.array(objects, np.float64).reshape(-1, N_COLUMNS),
    )


def _frame_number_of(data: bytes) -> int | None:
    """Field 2 of a message without decoding the rest; None when the bytes do not parse."""
    number = 0
    try:
        for field, wire, value in iter_fields(data):
            if field == 2 and wire == VARINT:
                number = _signed(value, 32)
    except ProtobufDecodeError:
        return None
    return number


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
