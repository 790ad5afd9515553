from collections import Counter

import numpy as np
import pandas as pd
import pytest

from hrp_pipeline import contract
from hrp_pipeline.detect.classical import ClassicalConfig, analyse_hand, clip_breadths, detect_clip, detect_frame, hands_in
from hrp_pipeline.detect.metrics import box_iou, detection_metrics
from hrp_pipeline.detect.pipeline import collect
from hrp_pipeline.detect.types import LEFT, RIGHT, ClipDetections
from hrp_pipeline.ingest.pipeline import append_truth_rows
from hrp_pipeline.worlds.synthetic import SyntheticConfig, generate_clip


@pytest.fixture(scope="module")
def synthetic_run():
    """Classical detections and ground truth of 6 default-size synthetic clips."""
    config = SyntheticConfig(n_clips=6, frames_per_clip=40, style="procedural")
    detections, truth = [], {name: [] for name in contract.GROUND_TRUTH_SCHEMA.names}
    for index in range(config.n_clips):
        clip = generate_clip(config, index)
        found = ClipDetections(clip.clip_id)
        for t, frame in enumerate(clip.frames):
            found.hands.extend(detect_frame(frame, ClassicalConfig(), t))
        detections.append(found)
        append_truth_rows(clip.clip_id, clip.truth, truth)
    return collect(detections), pd.DataFrame(truth)


def test_classical_matches_the_synthetic_ground_truth(synthetic_run):
    detections, truth = synthetic_run
    m = detection_metrics(detections, truth)
    assert m["hand_recall"] >= 0.98  # found, and on the right side (matched by side)
    assert m["hand_box_iou_median"] >= 0.8
    assert m["wrist_error_px_median"] <= 2.5  # 2% of the 128 px frame
    assert m["contact_state_accuracy"] >= 0.93
    assert m["object_box_iou_median"] >= 0.75
    assert m["n_contact_frames"] > 50


def test_sides_follow_the_forearm(synthetic_run):
    detections, truth = synthetic_run
    sides = truth.groupby("clip_id").hand_side.first()
    assert {LEFT, RIGHT} <= set(sides)  # the sample has both hands
    found = detections.groupby("clip_id").hand_side.agg(lambda s: s.mode()[0])
    assert (found == sides).all()


def test_no_skin_no_hand():
    rng = np.random.default_rng(0)
    table = rng.integers(60, 90, (96, 96, 3), dtype=np.uint8)
    table[..., 2] += 40  # bluish grey: outside both skin boxes
    assert detect_frame(table, ClassicalConfig()) == []


def test_box_iou_by_hand():
    a = np.array([[0, 0, 9, 9]])  # 100 px
    b = np.array([[5, 0, 14, 9]])  # 100 px, overlapping 50
    assert box_iou(a, b)[0] == pytest.approx(50 / 150)
    assert box_iou(a, a)[0] == 1.0
    assert box_iou(a, np.array([[20, 20, 30, 30]]))[0] == 0.0


@pytest.mark.parametrize("field, value", [("max_hands", 0), ("min_hand_area", 1.5), ("hand_length_ratio", 0)])
def test_config_validation(field, value):
    with pytest.raises(ValueError, match=field):
        ClassicalConfig(**{field: value})


@pytest.mark.parametrize("field, value", [("bootstrap", "motion"), ("max_size_change", -1), ("max_skin_share", 0),
                                          ("max_hand_area", 1.5), ("min_model_frames", 0), ("max_breadth_change", 0)])
def test_new_config_validation(field, value):
    with pytest.raises(ValueError, match=field):
        ClassicalConfig(**{field: value})


def _arm(palm_width: int, centre: int = 68) -> np.ndarray:
    """A drawn right arm entering from the bottom border: a forearm 11 px wide (rows 80-127), a
    palm ``palm_width`` px wide (rows 50-79) and one finger with a one-pixel tip at (centre, 40)."""
    mask = np.zeros((128, 128), bool)
    mask[80:, centre - 5:centre + 6] = True
    half = palm_width // 2
    mask[50:80, centre - half:centre - half + palm_width] = True
    mask[41:50, centre - 1:centre + 2] = True
    mask[40, centre] = True
    return mask


def test_the_hand_length_follows_the_breadth_it_is_given():
    """Fingertip at y 40, entry at y 127 (axis length 87): the wrist lies 1.6 breadths back."""
    arm = _arm(palm_width=25)
    own = analyse_hand(arm, 1.6)
    assert own.side == RIGHT and own.breadth == 25
    assert own.wrist == pytest.approx((68, 127 - (87 - 1.6 * 25)), abs=0.5)
    given = analyse_hand(arm, 1.6, {RIGHT: 20.0})
    assert given.breadth == 25  # the frame's own breadth is still what it measured
    assert given.wrist == pytest.approx((68, 127 - (87 - 1.6 * 20)), abs=0.5)
    assert analyse_hand(arm, 1.6, {LEFT: 20.0}).wrist == own.wrist  # the other side's breadth is not this hand's


def test_a_hand_much_broader_than_the_clips_is_dropped_and_counted():
    config = ClassicalConfig()  # max_breadth_change 0.15
    merged = _arm(palm_width=37)  # a palm merged with a skin-coloured object it touches
    assert len(hands_in(merged, config)) == 1  # on its own, the frame cannot tell
    skipped = Counter()
    assert hands_in(merged, config, skipped, {RIGHT: 25.0}) == []
    assert skipped == {"implausible_hand_shape": 1}
    kept = hands_in(_arm(palm_width=27), config, Counter(), {RIGHT: 25.0}, clip_length=False)
    assert len(kept) == 1 and kept[0].wrist == analyse_hand(_arm(palm_width=27), 1.6).wrist  # its own length


def test_the_clips_breadth_leaves_the_merged_frames_out():
    hands = [analyse_hand(_arm(width), 1.6) for width in (24, 25, 27, 40, 42)]
    hands += [analyse_hand(_arm(31, centre=40), 1.6)]  # a left hand
    assert [hand.side for hand in hands] == [RIGHT] * 5 + [LEFT]
    # Plain median of the right hands 27; of those within 15 % of it, 25.
    assert clip_breadths(hands, 0.15) == {RIGHT: 25.0, LEFT: 31.0}


@pytest.fixture(scope="module")
def realistic_run():
    """Classical detections (default config) and truth of 8 default realistic clips (photo tables)."""
    config = SyntheticConfig(n_clips=8, frames_per_clip=64)
    detections, truth, skipped = [], {name: [] for name in contract.GROUND_TRUTH_SCHEMA.names}, []
    for index in range(config.n_clips):
        clip = generate_clip(config, index)
        found = detect_clip(clip.clip_id, clip.frames, ClassicalConfig())
        detections.append(found)
        skipped.append(found.skipped)
        append_truth_rows(clip.clip_id, clip.truth, truth)
    return collect(detections), pd.DataFrame(truth), skipped


@pytest.mark.slow
def test_realistic_hands_are_found_or_counted(realistic_run):
    """Photo tables (wood, skin-toned, warm, grey; light to dark skin): measured, not assumed.

    Measured here on these 8 clips: hand recall 0.68, wrist error median 2.06 px, p90 7.1 px
    (on the 16 default clips 0.65, 1.94 px and 4.7 px). Objects are not found on photo tables
    (documented).
    """
    detections, truth, skipped = realistic_run
    m = detection_metrics(detections, truth)
    assert m["hand_recall"] >= 0.5, m
    assert m["wrist_error_px_median"] <= 2.56, m  # 2 % of the 128 px frame
    assert m["wrist_error_px_p90"] <= 10, m
    per_clip = detections.groupby("clip_id").frame_index.nunique()
    for clip_id, counts in zip(sorted(truth.clip_id.unique()), skipped):
        with_hands = int(per_clip.get(clip_id, 0))
        cannot_tell = sum(n for reason, n in counts.items() if reason.startswith(("implausible", "cannot_tell")))
        assert with_hands + cannot_tell >= 64 * 0.9, (clip_id, with_hands, dict(counts))


def test_without_the_bootstrap_the_colour_boxes_cannot_tell_on_photo_tables():
    config = SyntheticConfig(n_clips=2, frames_per_clip=40)
    for index in range(config.n_clips):
        clip = generate_clip(config, index)
        found = detect_clip(clip.clip_id, clip.frames, ClassicalConfig(bootstrap="none"))
        implausible = sum(n for reason, n in found.skipped.items() if reason.startswith("implausible"))
        assert implausible >= 0.9 * len(clip.frames), dict(found.skipped)
        for hand in found.hands:
            x1, y1, x2, y2 = hand.box
            assert (x2 - x1 + 1) * (y2 - y1 + 1) <= ClassicalConfig().max_hand_area * clip.frames[0].size / 3
