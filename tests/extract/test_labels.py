"""Label extraction on synthetic clips with detections taken from the ground truth.

Perfect detections isolate the label logic (smoothing, first contact, homography chains, GMM,
projections) from the detector; the stage test covers the detector's part.
"""

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hrp_pipeline import contract
from hrp_pipeline.detect.types import NO_CONTACT, PORTABLE
from hrp_pipeline.extract.config import ExtractConfig
from hrp_pipeline.extract.labels import clip_labels, first_contact, tracks_of
from hrp_pipeline.extract.qa import label_qa
from hrp_pipeline.ingest.pipeline import append_truth_rows
from hrp_pipeline.worlds.synthetic import SyntheticConfig, generate_clip

K = 12  # a short horizon keeps the clips short


def truth_detections(clip) -> pd.DataFrame:
    """Detections table rows that say exactly what the ground truth says."""
    t = clip.truth
    n = len(t.contact_state)
    in_contact = t.contact_state > 0
    return pd.DataFrame({
        "clip_id": clip.clip_id,
        "frame_index": np.arange(n),
        "hand_side": t.hand_side,
        "hand_box": list(t.hand_box.astype(float)),
        "hand_score": 1.0,
        "contact_state": t.contact_state.astype(int),
        "has_object": in_contact,
        "object_box": [list(b) if c else [0.0] * 4 for b, c in zip(t.object_box.astype(float), in_contact)],
        "object_score": in_contact.astype(float),
        "wrist_xy": list(t.wrist_xy.astype(float)),
        "wrist_from_detector": True,
    })


@pytest.fixture(scope="module")
def clips():
    return [generate_clip(SyntheticConfig(n_clips=3, frames_per_clip=40, style="procedural"), i) for i in range(3)]


def truth_table(clips) -> pd.DataFrame:
    columns = {name: [] for name in contract.GROUND_TRUTH_SCHEMA.names}
    for clip in clips:
        append_truth_rows(clip.clip_id, clip.truth, columns)
    return pd.DataFrame(columns)


def test_labels_from_perfect_detections_match_the_truth(clips):
    config = ExtractConfig(future_offset=K, workers=1)
    rows, errors = [], []
    for clip in clips:
        result = clip_labels(clip.clip_id, clip.frames, truth_detections(clip), config, clip.truth.plane_to_frame)
        assert result.contact_frame == clip.truth.contact_frame
        assert result.hand_side == clip.truth.hand_side
        rows.append(pd.DataFrame(result.columns))
        errors += result.homography_errors_px
    labels = pd.concat(rows, ignore_index=True)
    qa = label_qa(labels, truth_table(clips), (128, 128), K, errors)
    assert qa["wrist_error_frac_median"] < 0.01
    assert qa["object_iou_median"] > 0.9
    assert qa["contact_error_frac_median"] < 0.02
    assert qa["homography_error_px_median"] < 1.0
    assert qa["hand_label_coverage"] > 0.95
    assert qa["false_contact_labels"] == 0 and qa["false_object_labels"] == 0
    # Contact labels only before contact (the default), hand labels only where t + k exists.
    with_contact = labels[labels.contact_frame >= 0]
    assert (with_contact.frame_index[with_contact.contact_mask] < with_contact.contact_frame[with_contact.contact_mask]).all()
    assert (labels.frame_index[labels.hand_mask] < 40 - K).all()


def test_masked_labels_are_zero_and_values_in_range(clips):
    clip = clips[0]
    result = clip_labels(clip.clip_id, clip.frames, truth_detections(clip),
                         ExtractConfig(future_offset=K, sample_frames="all", workers=1))
    labels = pd.DataFrame(result.columns)
    assert len(labels) == 40  # sample_frames: all keeps every frame
    for name in ("contact", "hand", "object"):
        values = np.stack(labels[name].map(np.asarray))
        mask = labels[f"{name}_mask"].to_numpy()
        assert np.isfinite(values).all()
        assert (values[~mask] == 0).all()
        assert ((values[mask] >= 0) & (values[mask] <= 1)).all()


def test_contact_label_frames_all_and_stride(clips):
    clip = next(c for c in clips if c.truth.contact_frame > 0)
    detections = truth_detections(clip)
    result = clip_labels(clip.clip_id, clip.frames, detections,
                         ExtractConfig(future_offset=K, contact_label_frames="all", frame_stride=3, workers=1))
    labels = pd.DataFrame(result.columns)
    assert (labels.frame_index % 3 == 0).all()
    assert (labels.frame_index[labels.contact_mask] >= clip.truth.contact_frame).any()


def test_a_clip_without_hands_has_no_labels(clips):
    clip = clips[0]
    empty = truth_detections(clip).iloc[0:0]
    result = clip_labels(clip.clip_id, clip.frames, empty, ExtractConfig(future_offset=K, sample_frames="all"))
    labels = pd.DataFrame(result.columns)
    assert not labels[["contact_mask", "hand_mask", "object_mask"]].to_numpy().any()
    assert result.contact_frame == -1 and result.hand_side == -1


def test_blank_frames_mask_the_labels_that_need_them(clips):
    clip = next(c for c in clips if c.truth.contact_frame > 0)
    frames = clip.frames.copy()
    frames[5] = 128  # a blank frame: no features, no homography into or out of it
    result = clip_labels(clip.clip_id, frames, truth_detections(clip),
                         ExtractConfig(future_offset=K, sample_frames="all", workers=1))
    labels = pd.DataFrame(result.columns).set_index("frame_index")
    # Frame 0's object label needs the chain from the contact frame across frame 5: masked, not identity.
    assert not labels.loc[0, "object_mask"] and not labels.loc[0, "contact_mask"]
    assert result.counts["object_no_homography"] > 0
    assert labels.loc[clip.truth.contact_frame, "object_mask"]  # no chain needed at the contact frame itself


def test_first_contact_on_a_smoothed_sequence_with_a_flicker():
    n = 30
    in_contact = np.zeros(n, bool)
    in_contact[[4]] = True  # a one-frame flicker
    in_contact[18:] = True
    detections = pd.DataFrame({
        "frame_index": np.arange(n), "hand_side": 1, "hand_box": [[0, 0, 5, 5]] * n, "hand_score": 1.0,
        "contact_state": np.where(in_contact, PORTABLE, NO_CONTACT), "has_object": in_contact,
        "object_box": [[1, 1, 4, 4]] * n, "wrist_xy": [[1, 1]] * n,
    })
    track = tracks_of(detections)[1]
    config = ExtractConfig(smoothing_window=7, smoothing_polyorder=2)
    assert track.frames[first_contact(track, n, config)] == 18


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_random_detection_sequences_never_give_bad_values(clips, data):
    clip = clips[1]
    n = 40
    frames_present = data.draw(st.lists(st.booleans(), min_size=n, max_size=n))
    rows = []
    for t in range(n):
        if not frames_present[t]:
            continue
        x1 = data.draw(st.floats(0, 100))
        y1 = data.draw(st.floats(0, 100))
        box = [x1, y1, x1 + data.draw(st.floats(1, 27)), y1 + data.draw(st.floats(1, 27))]
        contact = data.draw(st.sampled_from([NO_CONTACT, PORTABLE, 4]))
        wrist = [data.draw(st.floats(-50, 200)), data.draw(st.floats(-50, 200))]
        obj = [v + 5 for v in box]
        corrupt = data.draw(st.sampled_from(["none"] * 8 + ["hand", "object", "wrist"]))  # NaN anywhere
        if corrupt == "hand":
            box[data.draw(st.integers(0, 3))] = float("nan")
        elif corrupt == "object":
            obj[data.draw(st.integers(0, 3))] = float("nan")
        elif corrupt == "wrist":
            wrist[data.draw(st.integers(0, 1))] = float("nan")
        rows.append({"clip_id": clip.clip_id, "frame_index": t, "hand_side": data.draw(st.sampled_from([0, 1])),
                     "hand_box": box, "hand_score": 1.0, "contact_state": contact, "has_object": contact > 0,
                     "object_box": obj, "object_score": 1.0, "wrist_xy": wrist, "wrist_from_detector": True})
    detections = pd.DataFrame(rows, columns=truth_detections(clip).columns)
    result = clip_labels(clip.clip_id, clip.frames, detections,
                         ExtractConfig(future_offset=K, sample_frames="all", workers=1))
    labels = pd.DataFrame(result.columns)
    for name in ("contact", "hand", "object"):
        values = np.stack(labels[name].map(np.asarray))
        assert np.isfinite(values).all() and (values >= 0).all() and (values <= 1).all()
        assert (values[~labels[f"{name}_mask"].to_numpy()] == 0).all()
