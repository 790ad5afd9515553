"""Import of 100DOH arrays written with np.savez in the documented layout."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hrp_pipeline.detect.doh import DetectionInputError
from hrp_pipeline.detect.doh_arrays import (
    DohArraysConfig,
    clip_files,
    detection_file,
    import_clip,
    nearest_box,
    orphan_files,
    wrist_file,
)
from hrp_pipeline.detect.types import FIXED, LEFT, PORTABLE, RIGHT

CONFIG = DohArraysConfig(path="dets")


def row(box, score=0.9, contact=0, mag=0.0, dx=0.0, dy=0.0, lr=RIGHT):
    return [*box, score, contact, mag, dx, dy, lr]


def save(folder: Path, clip_id: str, suffix: str = ".npz", **arrays) -> Path:
    path = folder / (clip_id + suffix)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:  # a file object: np.savez would otherwise append ".npz"
        np.savez(f, **{k: np.asarray(v, dtype=float) for k, v in arrays.items()})
    return path


def test_coordinates_are_scaled_from_the_detector_image(tmp_path):
    # the detector saw 200 high x 400 wide, the clip is 100 x 100: x / 4, y / 2
    save(tmp_path, "c", image_size=[200, 400], hand_dets_2=[row((40, 20, 120, 100), lr=LEFT)])
    clip = import_clip(tmp_path, "c", n_frames=4, frame_hw=(100, 100), config=CONFIG)
    assert clip.clip_id == "c" and not clip.skipped
    (hand,) = clip.hands
    assert (hand.frame_index, hand.side, hand.box) == (2, LEFT, (10.0, 10.0, 30.0, 50.0))


def test_default_image_size_is_the_frame_size(tmp_path):
    save(tmp_path, "c", hand_dets_0=[row((40, 20, 120, 100))])
    (hand,) = import_clip(tmp_path, "c", 1, (128, 128), CONFIG).hands
    assert hand.box == (40.0, 20.0, 120.0, 100.0)


def test_thresholds(tmp_path):
    save(tmp_path, "c",
         hand_dets_0=[row((0, 0, 10, 10), score=0.49), row((20, 0, 30, 10), score=0.51)],
         obj_dets_0=[row((0, 20, 10, 30), score=0.49)])
    clip = import_clip(tmp_path, "c", 1, (64, 64), CONFIG)
    assert [h.score for h in clip.hands] == [0.51]
    assert clip.skipped == {"hand_below_threshold": 1, "object_below_threshold": 1}
    lenient = import_clip(tmp_path, "c", 1, (64, 64), DohArraysConfig(hand_threshold=0.4))
    assert [h.score for h in lenient.hands] == [0.49, 0.51]


def test_matching_through_the_file(tmp_path):
    # hand centre (10, 10); objects centred at (30, 10) and (110, 10); the offset points 100 px right
    save(tmp_path, "c",
         hand_dets_1=[row((0, 0, 20, 20), contact=PORTABLE, mag=0.01, dx=1.0)],
         obj_dets_1=[row((25, 5, 35, 15), score=0.8), row((105, 5, 115, 15), score=0.7)])
    (hand,) = import_clip(tmp_path, "c", 2, (64, 128), CONFIG).hands
    assert hand.object_box == (105.0, 5.0, 115.0, 15.0) and hand.object_score == pytest.approx(0.7)


def test_bad_rows_are_counted(tmp_path):
    save(tmp_path, "c", hand_dets_0=[
        row((0, 0, 10, 10)), row((np.nan, 0, 10, 10)), row((10, 0, 5, 10)),
        row((200, 200, 210, 210)), row((-5, -5, 10, 10), contact=FIXED)])
    clip = import_clip(tmp_path, "c", 1, (64, 64), CONFIG)
    assert [h.box for h in clip.hands] == [(0.0, 0.0, 10.0, 10.0), (0.0, 0.0, 10.0, 10.0)]
    assert clip.skipped == {"hand_non_finite": 1, "hand_empty_box": 1, "hand_outside_frame": 1}


def test_clip_ids_with_slashes_and_dots_are_subfolders(tmp_path):
    save(tmp_path, "kitchen/a.mp4", hand_dets_0=[row((0, 0, 10, 10))])
    assert detection_file(tmp_path, "kitchen/a.mp4") == tmp_path / "kitchen" / "a.mp4.npz"
    assert wrist_file(tmp_path, "kitchen/a.mp4") == tmp_path / "kitchen" / "a.mp4.wrist.npz"
    assert len(import_clip(tmp_path, "kitchen/a.mp4", 1, (64, 64), CONFIG).hands) == 1
    for bad in ("../x", "a//b", "", "/abs"):
        with pytest.raises(ValueError):
            detection_file(tmp_path, bad)


def test_missing_file_is_a_clip_without_detections(tmp_path):
    clip = import_clip(tmp_path, "nothing", 10, (64, 64), CONFIG)
    assert clip.hands == [] and clip.skipped == {"no_detection_file": 1}


def test_clip_files_and_orphans(tmp_path):
    a = save(tmp_path, "a", hand_dets_0=[row((0, 0, 10, 10))])
    a_wrist = save(tmp_path, "a", ".wrist.npz", left_0=np.zeros((21, 2)))
    b = save(tmp_path, "sub/b", hand_dets_0=[row((0, 0, 10, 10))])
    stray = save(tmp_path, "sub/old", hand_dets_0=[row((0, 0, 10, 10))])
    (tmp_path / "notes.txt").write_text("not an npz")
    assert clip_files(tmp_path, "a") == [a, a_wrist]
    assert clip_files(tmp_path, "sub/b") == [b]
    assert clip_files(tmp_path, "missing") == []
    assert orphan_files(tmp_path, ["a", "sub/b"]) == [stray]
    assert orphan_files(tmp_path, ["a"]) == [b, stray]
    assert orphan_files(tmp_path / "absent", ["a"]) == []


def test_wrist_side_file(tmp_path):
    # image 200 x 400 -> frame 100 x 100 (x / 4, y / 2), like the hand boxes
    save(tmp_path, "c", image_size=[200, 400],
         hand_dets_0=[row((40, 20, 120, 100), lr=LEFT),
                      row((200, 20, 240, 60), lr=RIGHT), row((300, 20, 340, 60), lr=RIGHT)],
         hand_dets_1=[row((40, 20, 120, 100), lr=LEFT)])
    left = np.zeros((21, 3))
    left[0] = (80, 60, 0.9)
    right = np.zeros((21, 2))
    right[0] = (320, 40)  # inside the second right hand
    missed = np.zeros((21, 3))  # OpenPose's (0, 0, 0): not found
    save(tmp_path, "c", ".wrist.npz", left_0=left, right_0=right, left_1=missed, right_1=right)
    clip = import_clip(tmp_path, "c", 2, (100, 100), CONFIG)
    wrists = [(h.frame_index, h.side, h.wrist_xy) for h in clip.hands]
    assert wrists == [(0, LEFT, (20.0, 30.0)), (0, RIGHT, None), (0, RIGHT, (80.0, 20.0)), (1, LEFT, None)]
    assert clip.skipped == {"wrist_invalid": 1, "wrist_without_hand": 1}


def test_wrist_goes_to_the_nearest_box():
    boxes = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [0, 0, 100, 100]], float)
    assert nearest_box(boxes[:2], np.array([18, 5])) == 1  # 2 px from box 1, 8 from box 0
    assert nearest_box(boxes, np.array([25, 5])) == 1  # inside 1 and 2: nearer the centre of 1
    assert nearest_box(boxes[:2], np.array([5, 50])) == 0
    # the box that contains the wrist wins over a nearer centre
    assert nearest_box(np.array([[0, 0, 10, 10], [12, 0, 200, 10]]), np.array([13, 5])) == 1


@pytest.mark.parametrize("arrays, match", [
    ({"left_0": np.zeros((20, 2))}, r"frame 0: .*\(21, 2\) or \(21, 3\)"),
    ({"left_9": np.zeros((21, 2))}, r"frame 9: .*the clip has 2 frames"),
    ({"wrist_0": np.zeros((21, 2))}, r"unexpected key 'wrist_0'"),
])
def test_bad_wrist_file(tmp_path, arrays, match):
    save(tmp_path, "c", hand_dets_0=[row((0, 0, 10, 10))])
    path = save(tmp_path, "c", ".wrist.npz", **arrays)
    with pytest.raises(DetectionInputError, match=match) as err:
        import_clip(tmp_path, "c", 2, (64, 64), CONFIG)
    assert err.value.path == path


def test_wrong_width_names_file_and_frame(tmp_path):
    path = save(tmp_path, "c", hand_dets_3=np.zeros((2, 9)))
    with pytest.raises(DetectionInputError, match=r"c\.npz, frame 3: .*N x 10") as err:
        import_clip(tmp_path, "c", 5, (64, 64), CONFIG)
    assert err.value.path == path and err.value.frame == 3


def test_frame_beyond_the_clip(tmp_path):
    save(tmp_path, "c", obj_dets_8=[row((0, 0, 10, 10))])
    with pytest.raises(DetectionInputError, match=r"c\.npz, frame 8: .*the clip has 8 frames"):
        import_clip(tmp_path, "c", 8, (64, 64), CONFIG)


@pytest.mark.parametrize("key", ["hand_dets_x", "hand_dets_-1", "hand_dets", "hands_0"])
def test_unparseable_key(tmp_path, key):
    save(tmp_path, "c", **{key: np.zeros((0, 10))})
    with pytest.raises(DetectionInputError, match=f"unexpected key '{key}'"):
        import_clip(tmp_path, "c", 8, (64, 64), CONFIG)


def test_duplicate_frame_keys(tmp_path):
    save(tmp_path, "c", hand_dets_1=np.zeros((0, 10)), hand_dets_01=np.zeros((0, 10)))
    with pytest.raises(DetectionInputError, match="frame 1: two keys"):
        import_clip(tmp_path, "c", 8, (64, 64), CONFIG)


@pytest.mark.parametrize("size", [[0, 100], [100], [np.nan, 100]])
def test_bad_image_size(tmp_path, size):
    save(tmp_path, "c", image_size=size)
    with pytest.raises(DetectionInputError, match="image_size"):
        import_clip(tmp_path, "c", 8, (64, 64), CONFIG)


def test_corrupt_npz(tmp_path):
    path = save(tmp_path, "c", hand_dets_0=np.ones((50, 10)))
    data = path.read_bytes()
    for broken in (b"this is not a zip file at all", data[: len(data) // 2],
                   data[:80] + bytes(b ^ 0xFF for b in data[80:200]) + data[200:]):
        path.write_bytes(broken)
        with pytest.raises(DetectionInputError, match=r"c\.npz") as err:
            import_clip(tmp_path, "c", 8, (64, 64), CONFIG)
        assert err.value.path == path
    with path.open("wb") as f:
        np.save(f, np.zeros(3))  # a .npy array under the npz name
    with pytest.raises(DetectionInputError, match="npz archive"):
        import_clip(tmp_path, "c", 8, (64, 64), CONFIG)


def test_pickled_arrays_are_refused(tmp_path):
    path = tmp_path / "c.npz"
    with path.open("wb") as f:
        np.savez(f, hand_dets_0=np.array([object()], dtype=object))
    with pytest.raises(DetectionInputError, match=r"c\.npz"):
        import_clip(tmp_path, "c", 8, (64, 64), CONFIG)


def test_config_validates_itself():
    for bad in ({"hand_threshold": 1.5}, {"object_threshold": -0.1}, {"hand_threshold": True},
                {"path": 3}):
        with pytest.raises(ValueError):
            DohArraysConfig(**bad)
    with pytest.raises(dataclasses.FrozenInstanceError):
        CONFIG.hand_threshold = 0.1
    assert DohArraysConfig().hand_threshold == DohArraysConfig().object_threshold == 0.5
