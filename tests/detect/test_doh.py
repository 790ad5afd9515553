"""100DOH conventions: validation, thresholds, hand-object matching, scaling (values by hand)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hrp_pipeline.detect.doh import (
    DetectionInputError,
    apply_threshold,
    doh_targets,
    epic_targets,
    frame_hands,
    match_objects,
    scale_boxes,
    scale_points,
    validate_rows,
)
from hrp_pipeline.detect.types import LEFT, PORTABLE, RIGHT


def row(box, score=0.9, contact=0, mag=0.0, dx=0.0, dy=0.0, lr=RIGHT):
    return [*box, score, contact, mag, dx, dy, lr]


def test_error_names_file_and_frame():
    err = DetectionInputError("dets/a.npz", "bad thing", frame=7)
    assert str(err) == "dets/a.npz, frame 7: bad thing"
    assert str(DetectionInputError("dets/a.npz", "bad thing")) == "dets/a.npz: bad thing"
    assert isinstance(err, ValueError)
    assert (err.path, err.frame, err.detail) == (Path("dets/a.npz"), 7, "bad thing")
    alone = DetectionInputError("clip c has no video")  # a problem that concerns no file
    assert (str(alone), alone.path) == ("clip c has no video", None)
    for original in (err, alone):  # errors cross process boundaries (the stage's worker pool)
        copy = pickle.loads(pickle.dumps(original))
        assert (str(copy), copy.path, copy.frame, copy.detail) == (
            str(original), original.path, original.frame, original.detail)


@pytest.mark.parametrize("shape", [(3, 9), (3, 11), (10,), (2, 3, 10)])
def test_wrong_shape_names_file_and_frame(shape):
    with pytest.raises(DetectionInputError, match=r"clip\.npz, frame 4: .*N x 10"):
        validate_rows(np.zeros(shape), (100, 100), kind="hand", path="clip.npz", frame=4)


def test_non_numeric_rows_raise():
    with pytest.raises(DetectionInputError, match="numeric"):
        validate_rows(np.array([["a"] * 10]), (100, 100), kind="hand", path="f", frame=0)


def test_empty_arrays_are_no_rows():
    for empty in (np.zeros((0, 10)), np.zeros((0,)), []):
        kept, dropped = validate_rows(empty, (100, 100), kind="hand", path="f", frame=0)
        assert kept.shape == (0, 10) and not dropped


def test_bad_rows_are_dropped_and_counted_by_reason():
    rows = np.array([
        row((10, 10, 20, 20)),                      # good
        row((np.nan, 10, 20, 20)),                  # non_finite
        row((10, 10, 20, 20), dy=np.inf),           # non_finite (a hand's offset counts)
        row((10, 10, 20, 20), score=1.5),           # bad_score
        row((20, 10, 10, 20)),                      # empty_box: x2 < x1
        row((10, 10, 10, 20)),                      # empty_box: x2 == x1
        row((10, 20, 20, 20)),                      # empty_box: y2 == y1
        row((10, 10, 20, 20), contact=5),           # bad_contact_state
        row((10, 10, 20, 20), contact=2.5),         # bad_contact_state
        row((10, 10, 20, 20), lr=2),                # bad_side
        row((10, 10, 20, 20), lr=0.5),              # bad_side
        row((150, 10, 180, 20)),                    # outside_frame (right of a 100-wide image)
        row((-30, 10, 0, 20)),                      # outside_frame (touches x=0 only)
        row((10, 60, 20, 70)),                      # outside_frame (below a 50-high image)
    ])
    kept, dropped = validate_rows(rows, (50, 100), kind="hand", path="f", frame=0)
    assert kept.tolist() == [row((10, 10, 20, 20))]
    assert dropped == {"non_finite": 2, "bad_score": 1, "empty_box": 3, "bad_contact_state": 2,
                       "bad_side": 2, "outside_frame": 3}


def test_object_rows_check_only_box_and_score():
    rows = np.array([row((10, 10, 20, 20), contact=9, mag=np.nan, lr=7)])
    kept, dropped = validate_rows(rows, (50, 100), kind="object", path="f", frame=0)
    assert len(kept) == 1 and not dropped


def test_partly_outside_boxes_are_clipped():
    rows = np.array([row((-10, -5, 30, 20)), row((90, 40, 130, 80))])
    kept, dropped = validate_rows(rows, (50, 100), kind="hand", path="f", frame=0)
    assert not dropped
    assert kept[:, :4].tolist() == [[0, 0, 30, 20], [90, 40, 100, 50]]


def test_threshold_keeps_at_or_above():
    rows = np.array([row((0, 0, 1, 1), score=s) for s in (0.49, 0.51, 0.5)])
    kept, n_dropped = apply_threshold(rows, 0.5)
    assert kept[:, 4].tolist() == [0.51, 0.5] and n_dropped == 1


def test_doh_target_is_centre_plus_scaled_offset():
    # centre (20, 20); 0.005 * 10000 = 50 px along (0.6, 0.8) -> (+30, +40)
    hands = np.array([row((10, 10, 30, 30), contact=PORTABLE, mag=0.005, dx=0.6, dy=0.8)])
    np.testing.assert_allclose(doh_targets(hands), [[50.0, 60.0]])


def test_epic_target_scales_the_normalised_vector():
    # centre (120, 70); (0.25 * 456, -0.5 * 256) = (114, -128)
    targets = epic_targets(np.array([[100, 50, 140, 90]]), np.array([[0.25, -0.5]]), (256, 456))
    np.testing.assert_allclose(targets, [[234.0, -58.0]])


def test_matching_follows_the_offset_to_the_farther_object():
    # hand centre (10, 10); object A centre (30, 10) is nearer the hand, B centre (110, 10)
    # farther; the offset (0.01 * 10000 = 100 px to the right) points at B.
    objects = np.array([[25, 5, 35, 15], [105, 5, 115, 15]], float)
    hands = np.array([row((0, 0, 20, 20), contact=PORTABLE, mag=0.01, dx=1.0, dy=0.0),
                      row((0, 0, 20, 20), contact=PORTABLE, mag=0.001, dx=1.0, dy=0.0),  # 10 px: A
                      row((0, 0, 20, 20), contact=0, mag=0.01, dx=1.0, dy=0.0)])  # no contact
    matched = match_objects(doh_targets(hands), hands[:, 5], objects)
    assert matched.tolist() == [1, 0, -1]


def test_matching_without_objects_is_unmatched():
    hands = np.array([row((0, 0, 20, 20), contact=PORTABLE, mag=0.01, dx=1.0)])
    assert match_objects(doh_targets(hands), hands[:, 5], np.zeros((0, 4))).tolist() == [-1]
    assert match_objects(np.zeros((0, 2)), np.zeros(0), np.ones((2, 4))).tolist() == []


def test_scaling_per_axis():
    # from 200 wide x 100 high to 400 wide x 50 high: x * 2, y * 0.5
    np.testing.assert_allclose(scale_boxes(np.array([[10, 20, 30, 40]]), (100, 200), (50, 400)),
                               [[20, 10, 60, 20]])
    np.testing.assert_allclose(scale_points(np.array([[10, 20]]), (100, 200), (50, 400)), [[20, 10]])
    with pytest.raises(ValueError):
        scale_boxes(np.zeros((1, 4)), (0, 200), (50, 400))


def test_frame_hands_end_to_end():
    # detector image 200 high x 400 wide -> frame 100 x 100: x / 4, y / 2
    hands = np.array([
        row((40, 20, 120, 100), score=0.9, contact=PORTABLE, mag=0.02, dx=1.0, dy=0.0, lr=LEFT),  # -> obj 1
        row((200, 20, 240, 60), score=0.8, contact=0, lr=RIGHT),
        row((0, 0, 10, 10), score=0.3),  # below threshold
        row((0, 0, np.nan, 10)),  # non-finite
    ])
    objects = np.array([
        row((100, 40, 140, 80), score=0.7),   # centre (120, 60): nearer the hand
        row((260, 40, 300, 80), score=0.6),   # centre (280, 60): the target (80 + 200, 60)
        row((270, 40, 290, 80), score=0.2),   # below threshold, although its centre is the target
    ])
    result, skipped = frame_hands(3, hands, objects, image_hw=(200, 400), frame_hw=(100, 100),
                                  path="f.npz")
    assert skipped == {"hand_below_threshold": 1, "hand_non_finite": 1, "object_below_threshold": 1}
    assert len(result) == 2
    left, right = result
    assert (left.frame_index, left.side, left.contact_state, left.score) == (3, LEFT, PORTABLE, 0.9)
    assert left.box == (10.0, 10.0, 30.0, 50.0)
    assert left.object_box == (65.0, 20.0, 75.0, 40.0) and left.object_score == 0.6
    assert right.box == (50.0, 10.0, 60.0, 30.0) and right.object_box is None and right.object_score == 0.0
    assert left.wrist_xy is None


finite = st.floats(-300, 300, allow_nan=False, allow_infinity=False)
any_float = st.one_of(finite, st.just(np.nan), st.just(np.inf), st.just(-np.inf),
                      st.integers(-1, 5).map(float), st.floats(0, 1))


@settings(max_examples=150, deadline=None)
@given(rows=hnp.arrays(np.float64, st.tuples(st.integers(0, 12), st.just(10)), elements=any_float),
       height=st.integers(1, 200), width=st.integers(1, 200), kind=st.sampled_from(["hand", "object"]))
def test_validated_rows_are_always_usable(rows, height, width, kind):
    kept, dropped = validate_rows(rows, (height, width), kind=kind, path="f", frame=0)
    assert len(kept) + sum(dropped.values()) == len(rows)
    boxes = kept[:, :4]
    assert np.isfinite(kept[:, :5]).all()
    assert (boxes[:, 2] > boxes[:, 0]).all() and (boxes[:, 3] > boxes[:, 1]).all()
    assert (boxes[:, [0, 2]] >= 0).all() and (boxes[:, [0, 2]] <= width).all()
    assert (boxes[:, [1, 3]] >= 0).all() and (boxes[:, [1, 3]] <= height).all()
    if kind == "hand":
        assert np.isfinite(kept).all()
        assert np.isin(kept[:, 5], [0, 1, 2, 3, 4]).all() and np.isin(kept[:, 9], [0, 1]).all()
