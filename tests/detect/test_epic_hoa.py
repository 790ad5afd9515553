"""EPIC-KITCHENS-100 detections: messages and files in the public format (a pickle of serialized
protobuf messages), built by a small hand-written encoder below, so that the schema the module
declares is checked against the published wire format and not against itself."""

from __future__ import annotations

import dataclasses
import logging
import pickle
import struct
from pathlib import Path

import pytest

from hrp_pipeline.detect.doh import DetectionInputError
from hrp_pipeline.detect.epic_hoa import (
    SCHEMA,
    Detections,
    EpicHoaConfig,
    ProtobufDecodeError,
    clip_files,
    decode_frame,
    import_clip,
    load_messages,
    video_frame_number,
)
from hrp_pipeline.detect.types import FIXED, LEFT, NO_CONTACT, PORTABLE, RIGHT

CONFIG = EpicHoaConfig(path="epic")


# --- a small protobuf encoder, by hand (the writer side of types.proto) -------------------------

def varint(value: int) -> bytes:
    value &= (1 << 64) - 1  # negative numbers: two's complement, 10 bytes
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def key(number: int, wire: int) -> bytes:
    return varint(number << 3 | wire)


def f_varint(number: int, value: int) -> bytes:
    return key(number, 0) + varint(value)


def f_float(number: int, value: float) -> bytes:
    return key(number, 5) + struct.pack("<f", value)


def f_bytes(number: int, payload: bytes) -> bytes:
    return key(number, 2) + varint(len(payload)) + payload


def bbox(left, top, right, bottom) -> bytes:
    return f_float(1, left) + f_float(2, top) + f_float(3, right) + f_float(4, bottom)


def hand(box, score=0.9, state=NO_CONTACT, offset=(0.0, 0.0), side=RIGHT) -> bytes:
    return (f_bytes(1, bbox(*box)) + f_float(2, score) + f_varint(3, state)
            + f_bytes(4, f_float(1, offset[0]) + f_float(2, offset[1])) + f_varint(5, side))


def obj(box, score=0.9) -> bytes:
    return f_bytes(1, bbox(*box)) + f_float(2, score)


def frame(video_id: str, number: int, hands=(), objects=()) -> bytes:
    return (f_bytes(1, video_id.encode()) + f_varint(2, number)
            + b"".join(f_bytes(3, h) for h in hands) + b"".join(f_bytes(4, o) for o in objects))


def write_video(folder: Path, video_id: str, n: int, special: dict[int, bytes] | None = None,
                protocol: int = 4) -> Path:
    """``n`` messages for frames 1..n (empty unless given in ``special``), pickled like the release."""
    special = special or {}
    messages = [special.get(i, frame(video_id, i)) for i in range(1, n + 1)]
    path = folder / f"{video_id}.pkl"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(messages, protocol=protocol))
    return path


# --- decoding: hand-made wire bytes against the schema declared in the module --------------------

def test_decode_hand_fields():
    data = frame("P01_01", 5, hands=[hand((0.25, 0.5, 0.5, 0.75), 0.75, PORTABLE, (0.125, -0.25), LEFT)])
    message = decode_frame(data)
    assert (message.video_id, message.frame_number) == ("P01_01", 5)
    assert message.hand_rows.tolist() == [[0.25, 0.5, 0.5, 0.75, 0.75, PORTABLE, 0.0, 0.125, -0.25, LEFT]]
    assert message.object_rows.shape == (0, 10)


def test_decode_objects_repeated_in_any_order():
    data = (frame("P01_01", 2, objects=[obj((0.25, 0.5, 0.75, 1.0), 0.5)])
            + f_bytes(4, obj((0.0, 0.0, 0.5, 0.5), 0.25)))  # a second repeated element, after the rest
    rows = decode_frame(data).object_rows
    assert rows.tolist() == [[0.25, 0.5, 0.75, 1.0, 0.5] + [0.0] * 5, [0.0, 0.0, 0.5, 0.5, 0.25] + [0.0] * 5]


def test_runtime_serialization_is_the_hand_made_wire_format():
    # what the EPIC library writes (the protobuf runtime) is byte for byte the encoder above
    # (with no field at its default value: proto3 leaves those out, the encoder writes them)
    message = Detections(video_id="P01_01", frame_number=300)
    h = message.hands.add(score=0.75, state=PORTABLE, side=RIGHT)
    h.bbox.left, h.bbox.top, h.bbox.right, h.bbox.bottom = 0.25, 0.5, 0.5, 0.75
    h.object_offset.x, h.object_offset.y = 0.125, -0.25
    o = message.objects.add(score=0.5)
    o.bbox.left, o.bbox.top, o.bbox.right, o.bbox.bottom = 0.25, 0.5, 0.75, 1.0
    assert message.SerializeToString() == frame(
        "P01_01", 300, hands=[hand((0.25, 0.5, 0.5, 0.75), 0.75, PORTABLE, (0.125, -0.25), RIGHT)],
        objects=[obj((0.25, 0.5, 0.75, 1.0), 0.5)])


def test_schema_names_and_enums_are_the_published_ones():
    # (field numbers and types are checked on the wire by the tests above; names and enum values
    # are not on the wire)
    assert (SCHEMA.package, SCHEMA.syntax) == ("model.detections", "proto3")
    assert [m.name for m in SCHEMA.message_type] == ["FloatVector", "BBox", "HandDetection", "ObjectDetection",
                                                     "Detections"]
    (hand_message,) = (m for m in SCHEMA.message_type if m.name == "HandDetection")
    enums = {e.name: [(v.name, v.number) for v in e.value] for e in hand_message.enum_type}
    assert enums == {"HandState": [("NO_CONTACT", 0), ("SELF_CONTACT", 1), ("ANOTHER_PERSON", 2),
                                   ("PORTABLE_OBJECT", 3), ("STATIONARY_OBJECT", 4)],
                     "HandSide": [("LEFT", 0), ("RIGHT", 1)]}
    assert (NO_CONTACT, PORTABLE, FIXED, LEFT, RIGHT) == (0, 3, 4, 0, 1)  # the project's numbers agree


def test_decode_defaults_and_unknown_fields():
    message = decode_frame(b"")
    assert (message.video_id, message.frame_number) == ("", 0)
    assert message.hand_rows.shape == (0, 10) and message.object_rows.shape == (0, 10)
    # unknown fields of every wire type (varint, fixed64, length-delimited, fixed32), before and
    # inside the messages, are skipped
    unknown = f_varint(9, 7) + key(10, 1) + b"\x00" * 8 + f_bytes(12, b"\xff\xff") + f_float(11, 1.0)
    message = decode_frame(unknown + frame("P01_01", 4, hands=[hand((0.25, 0.5, 0.5, 0.75), 0.75) + unknown]))
    assert (message.video_id, message.frame_number) == ("P01_01", 4)
    assert message.hand_rows.tolist() == [[0.25, 0.5, 0.5, 0.75, 0.75, NO_CONTACT, 0.0, 0.0, 0.0, RIGHT]]


@pytest.mark.parametrize("encoded, number", [
    (b"\x01", 1),
    (b"\xac\x02", 300),  # the protobuf docs' varint example
    (b"\xff\xff\xff\xff\x07", 2**31 - 1),
    (b"\xfd\xff\xff\xff\xff\xff\xff\xff\xff\x01", -3),  # negative int32: a 10-byte varint
])
def test_frame_number_varints(encoded, number):
    assert decode_frame(key(2, 0) + encoded).frame_number == number


def test_singular_fields_last_wins_and_submessages_merge():
    # frame_number given twice: the last one wins; a hand's bbox given twice merges (the second
    # sets only `right`)
    data = frame("P01_01", 7, hands=[hand((0.25, 0.5, 0.75, 1.0)) + f_bytes(1, f_float(3, 0.5))]) + f_varint(2, 8)
    message = decode_frame(data)
    assert message.frame_number == 8
    assert message.hand_rows[0, :4].tolist() == [0.25, 0.5, 0.5, 1.0]


def test_known_field_with_another_wire_type_is_an_unknown_field():
    # protobuf keeps a field whose wire type does not match the schema as an unknown field (it
    # could come from a schema that changed the field's type); the known field keeps its default.
    # (The hand-written decoder this module had before refused such a message.)
    message = decode_frame(frame("P01_01", 3) + f_float(2, 1.0) + f_varint(3, 1))
    assert (message.video_id, message.frame_number, len(message.hand_rows)) == ("P01_01", 3, 0)
    assert decode_frame(f_float(2, 1.0)).frame_number == 0


def test_out_of_range_enums_stay_integers():
    # proto3 enums are open: values outside the schema come through as the integers they are
    hands = [hand((0.0, 0.0, 0.25, 0.25), state=7), hand((0.5, 0.0, 0.75, 0.25), side=2),
             hand((0.0, 0.5, 0.25, 0.75), state=-1)]
    rows = decode_frame(frame("P01_01", 1, hands=hands)).hand_rows
    assert rows[:, 5].tolist() == [7, NO_CONTACT, -1] and rows[:, 9].tolist() == [RIGHT, 2, RIGHT]


@pytest.mark.parametrize("data", [
    f_bytes(3, b"abc")[:-1],            # payload runs past the end
    key(1, 5) + b"\x00\x00",            # fixed32 cut short (here an unknown field, still checked)
    key(2, 0) + b"\xac",                # truncated varint
    key(2, 0) + b"\xff" * 11,           # varint longer than 10 bytes
    key(1, 3),                          # group without its end (proto2 only)
    key(0, 0) + b"\x01",                # field number 0
    frame("P01_01", 1, hands=[b"\x0a\x07" + f_float(1, 0.5)]),  # a hand whose bbox runs past its end
    f_bytes(1, b"\xff\xfe"),            # video_id that is not UTF-8
])
def test_malformed_messages_raise(data):
    with pytest.raises(ProtobufDecodeError):
        decode_frame(data)


# --- frame mapping -------------------------------------------------------------------------------

def test_video_frame_number():
    assert video_frame_number(1.0, 0, 10.0, 50.0) == 51
    assert video_frame_number(1.0, 1, 10.0, 50.0) == 56
    assert video_frame_number(0.5, 1, 4.0, 60.0) == 46  # 0.75 s * 60 = 45 -> frame 46
    assert video_frame_number(0.0, 0, 10.0, 50.0) == 1
    assert video_frame_number(0.1, 4, 1.0, 50.0) == 206  # (0.1 + 4) * 50 = 204.99999999999997
    assert video_frame_number(0.0, 1, 3.0, 50.0) == 17  # 16.67 -> floor 16 -> frame 17


def test_clip_frames_pick_the_video_frames(tmp_path):
    # start 1.0 s, 10 fps, video at 50 fps: clip frames 0, 1, 2 are video frames 51, 56, 61
    box = {51: (0.0, 0.0, 0.25, 0.25), 56: (0.25, 0.0, 0.5, 0.25), 61: (0.5, 0.0, 0.75, 0.25)}
    special = {n: frame("P01_01", n, hands=[hand(b)]) for n, b in box.items()}
    special[52] = frame("P01_01", 52, hands=[hand((0.0, 0.5, 0.25, 0.75))])  # a neighbour, never picked
    write_video(tmp_path, "P01_01", 100, special)
    clip = import_clip(tmp_path, "P01_01", start_sec=1.0, fps=10.0, n_frames=3, frame_hw=(256, 456),
                       config=CONFIG, clip_id="clip-7")
    assert clip.clip_id == "clip-7" and not clip.skipped
    assert [(h.frame_index, h.box) for h in clip.hands] == [
        (0, (0.0, 0.0, 114.0, 64.0)), (1, (114.0, 0.0, 228.0, 64.0)), (2, (228.0, 0.0, 342.0, 64.0))]
    # start 1.02 s at 50 fps is video frame 52 (the neighbour)
    later = import_clip(tmp_path, "P01_01", 1.02, 10.0, 1, (256, 456), CONFIG)
    assert [h.box for h in later.hands] == [(0.0, 128.0, 114.0, 192.0)]


def test_frame_mapping_at_60_fps(tmp_path):
    special = {46: frame("P01_01", 46, hands=[hand((0.0, 0.0, 0.25, 0.25))]),
               31: frame("P01_01", 31, hands=[hand((0.5, 0.5, 0.75, 0.75))])}
    write_video(tmp_path, "P01_01", 60, special)
    clip = import_clip(tmp_path, "P01_01", 0.5, 4.0, 2, (256, 456), EpicHoaConfig(video_fps=60.0))
    assert [(h.frame_index, h.box) for h in clip.hands] == [
        (0, (228.0, 128.0, 342.0, 192.0)), (1, (0.0, 0.0, 114.0, 64.0))]


def test_coordinates_are_scaled_to_the_frame(tmp_path):
    special = {1: frame("P01_01", 1, hands=[hand((0.25, 0.5, 0.5, 0.75), side=LEFT, state=FIXED)])}
    write_video(tmp_path, "P01_01", 1, special)
    (h,) = import_clip(tmp_path, "P01_01", 0.0, 10.0, 1, (128, 256), CONFIG).hands
    assert (h.box, h.side, h.contact_state, h.object_box) == ((64.0, 64.0, 128.0, 96.0), LEFT, FIXED, None)


def test_matching_follows_the_normalised_offset(tmp_path):
    # hand centre (0.125, 0.5); object A centre (0.25, 0.5) is nearer, B centre (0.75, 0.5);
    # the offset (+0.625, 0) points at B
    hands = [hand((0.0, 0.25, 0.25, 0.75), state=PORTABLE, offset=(0.625, 0.0)),
             hand((0.0, 0.25, 0.25, 0.75), state=PORTABLE, offset=(0.125, 0.0), side=LEFT)]
    objects = [obj((0.125, 0.25, 0.375, 0.75), 0.75), obj((0.625, 0.25, 0.875, 0.75), 0.625)]
    write_video(tmp_path, "P01_01", 1, {1: frame("P01_01", 1, hands, objects)})
    right, left = import_clip(tmp_path, "P01_01", 0.0, 10.0, 1, (100, 200), CONFIG).hands
    assert right.object_box == (125.0, 25.0, 175.0, 75.0) and right.object_score == 0.625
    assert left.object_box == (25.0, 25.0, 75.0, 75.0) and left.object_score == 0.75


def test_thresholds(tmp_path):
    hands = [hand((0.0, 0.0, 0.25, 0.25), score=0.49), hand((0.5, 0.0, 0.75, 0.25), score=0.51)]
    objects = [obj((0.0, 0.5, 0.25, 0.75), 0.49)]
    write_video(tmp_path, "P01_01", 1, {1: frame("P01_01", 1, hands, objects)})
    clip = import_clip(tmp_path, "P01_01", 0.0, 10.0, 1, (256, 456), CONFIG)
    assert [h.score for h in clip.hands] == [pytest.approx(0.51)]
    assert clip.skipped == {"hand_below_threshold": 1, "object_below_threshold": 1}


def test_missing_frames_and_files(tmp_path):
    write_video(tmp_path, "P01_01", 3, {2: frame("P01_01", 2, hands=[hand((0.0, 0.0, 0.5, 0.5))])})
    # 10 fps at 50: clip frames 0..2 are video frames 1, 6, 11; only frame 1 exists (with no hands)
    clip = import_clip(tmp_path, "P01_01", 0.0, 10.0, 3, (256, 456), CONFIG)
    assert clip.hands == [] and clip.skipped == {"missing_frame": 2}
    nothing = import_clip(tmp_path, "P02_01", 0.0, 10.0, 3, (256, 456), CONFIG)
    assert nothing.hands == [] and nothing.skipped == {"no_detection_file": 1}


def test_unordered_file_is_looked_up_by_frame_number(tmp_path):
    messages = [frame("P01_01", 3, hands=[hand((0.5, 0.5, 0.75, 0.75))]), frame("P01_01", 1),
                frame("P01_01", 2, hands=[hand((0.0, 0.0, 0.25, 0.25))])]
    (tmp_path / "P01_01.pkl").write_bytes(pickle.dumps(messages))
    # 25 fps at 50: clip frames 0, 1 are video frames 1, 3
    clip = import_clip(tmp_path, "P01_01", 0.0, 25.0, 2, (256, 456), CONFIG)
    assert [(h.frame_index, h.box) for h in clip.hands] == [(1, (228.0, 128.0, 342.0, 192.0))]


def test_out_of_range_states_and_sides_are_dropped(tmp_path):
    hands = [hand((0.0, 0.0, 0.25, 0.25), state=7), hand((0.5, 0.0, 0.75, 0.25), side=2),
             hand((0.0, 0.5, 0.25, 0.75), state=-1), hand((0.5, 0.5, 0.75, 0.75), state=FIXED, side=LEFT)]
    write_video(tmp_path, "P01_01", 1, {1: frame("P01_01", 1, hands)})
    clip = import_clip(tmp_path, "P01_01", 0.0, 10.0, 1, (256, 456), CONFIG)
    assert [(h.side, h.contact_state) for h in clip.hands] == [(LEFT, FIXED)]
    assert clip.skipped == {"hand_bad_contact_state": 2, "hand_bad_side": 1}


def test_frame_number_of_another_wire_type_reads_as_missing(tmp_path):
    # frame 1's number as a float is an unknown field to protobuf: the message reads as frame 0,
    # so frame 1 has no message
    write_video(tmp_path, "P01_01", 2, {1: f_bytes(1, b"P01_01") + f_float(2, 1.0)})
    clip = import_clip(tmp_path, "P01_01", 0.0, 50.0, 2, (256, 456), CONFIG)
    assert clip.hands == [] and clip.skipped == {"missing_frame": 1}


def test_corrupt_message_found_by_frame_number_counts_as_corrupt(tmp_path):
    # frame 1 lies last and its hand is damaged: it is still found by its frame number (the
    # lookup reads only that field) and counted as corrupt, not as missing
    damaged = frame("P01_01", 1) + f_bytes(3, b"\x0a\x07" + f_float(1, 0.5))
    messages = [frame("P01_01", 2, hands=[hand((0.0, 0.0, 0.25, 0.25))]), frame("P01_01", 3), damaged]
    (tmp_path / "P01_01.pkl").write_bytes(pickle.dumps(messages))
    clip = import_clip(tmp_path, "P01_01", 0.0, 50.0, 3, (256, 456), CONFIG)
    # frame 3's expected position (3 - 1) holds the damaged message: corrupt as well
    assert clip.skipped == {"corrupt_message": 2}
    assert [h.frame_index for h in clip.hands] == [1]


def test_corrupt_message_skips_that_frame(tmp_path, caplog):
    good = frame("P01_01", 2, hands=[hand((0.0, 0.0, 0.25, 0.25))])
    write_video(tmp_path, "P01_01", 2, {1: frame("P01_01", 1, hands=[hand((0, 0, 1, 1))])[:-3], 2: good})
    with caplog.at_level(logging.WARNING):
        clip = import_clip(tmp_path, "P01_01", 0.0, 50.0, 2, (256, 456), CONFIG)
    assert clip.skipped == {"corrupt_message": 1}
    assert [h.frame_index for h in clip.hands] == [1]
    assert "P01_01.pkl, frame 1 of the video (clip frame 0)" in caplog.text


def test_message_of_another_video(tmp_path):
    path = write_video(tmp_path, "P01_01", 3, {2: frame("P01_02", 2)})
    with pytest.raises(DetectionInputError, match=r"P01_01\.pkl, frame 2 of the video \(clip frame 1\): .*'P01_02'") as err:
        import_clip(tmp_path, "P01_01", 0.0, 50.0, 3, (256, 456), CONFIG)
    assert err.value.path == path


class _Explodes:
    def __reduce__(self):
        return (Path.write_text, (Path("/nonexistent-dir/pwned"), "x"))


@pytest.mark.parametrize("content, match", [
    (b"not a pickle", "not a pickle of a list of bytes"),
    (pickle.dumps({"frames": []}), "got dict"),
    (pickle.dumps([b"ok", 3]), "item 1 is int"),
    (pickle.dumps([_Explodes()]), "refusing to load global"),
    (pickle.dumps([b"abc"], protocol=2), "refusing to load global _codecs.encode"),
    (pickle.dumps([b"abc"])[:-5], "not a pickle"),
])
def test_files_that_are_not_a_pickle_of_bytes(tmp_path, content, match):
    path = tmp_path / "P01_01.pkl"
    path.write_bytes(content)
    with pytest.raises(DetectionInputError, match=match) as err:
        import_clip(tmp_path, "P01_01", 0.0, 50.0, 1, (256, 456), CONFIG)
    assert err.value.path == path


@pytest.mark.parametrize("protocol", [3, 4, 5])
def test_load_messages_reads_lists_of_bytes(tmp_path, protocol):
    path = tmp_path / "v.pkl"
    path.write_bytes(pickle.dumps([b"a", b"", b"\x00" * 300], protocol=protocol))
    assert load_messages(path) == (b"a", b"", b"\x00" * 300)


def test_clip_files_and_download_layout(tmp_path):
    assert clip_files(tmp_path, "P01_101") == []
    nested = write_video(tmp_path / "P01" / "hand-objects", "P01_101", 1)
    assert clip_files(tmp_path, "P01_101") == [nested]
    flat = write_video(tmp_path, "P01_101", 1)
    assert clip_files(tmp_path, "P01_101") == [flat]  # the flat layout is tried first
    with pytest.raises(ValueError):
        clip_files(tmp_path, "../P01_101")


def test_config_validates_itself():
    for bad in ({"video_fps": 0.0}, {"video_fps": float("nan")}, {"hand_threshold": 2.0},
                {"object_threshold": -1.0}, {"path": None}):
        with pytest.raises(ValueError):
            EpicHoaConfig(**bad)
    with pytest.raises(dataclasses.FrozenInstanceError):
        CONFIG.video_fps = 60.0
    assert (EpicHoaConfig().video_fps, EpicHoaConfig().hand_threshold) == (50.0, 0.5)
