"""The real-data path end to end: an Ego4D download, 100DOH arrays and a public MAE checkpoint
(small files written by tests/realdata.py) through a real `dvc repro pretrain` in a throwaway
copy of the repository: ingest -> detect -> extract -> base_encoder -> pretrain."""

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from hrp_pipeline import load_clips
from hrp_pipeline.data import read_detections
from hrp_pipeline.encoders.checkpoints import load_encoder, read_native_metadata
from hrp_pipeline.data import read_labels
from tests.helpers import copy_repo, dvc
from tests.realdata import ENCODER_IMAGE_SIZE, FUTURE_OFFSET, load_expected, write_real_data

pytestmark = [pytest.mark.dvc, pytest.mark.slow]


@pytest.fixture(scope="module")
def repro(tmp_path_factory):
    """A repo copy pointed at the real-format inputs, after one `dvc repro pretrain`."""
    tmp = tmp_path_factory.mktemp("realdata")
    root, inputs = tmp / "repo", tmp / "inputs"
    run = copy_repo(root, write_real_data(inputs))
    out = dvc(run, "repro", "pretrain")
    return root, run, inputs, load_expected(inputs), out


def test_stages_ran(repro):
    _, _, _, expected, out = repro
    for stage in ("ingest", "detect", "extract", "base_encoder", "pretrain"):
        assert f"Running stage '{stage}'" in out
    assert "Running stage 'demos'" not in out
    n = len(expected["clips"])
    assert f"ingest (ego4d): kept {n} clips" in out
    assert f"filtered {expected['filtered']} Ego4D actions" in out
    assert f"cache: 0 hits, {n} misses" in out
    # The rejected action's npz matches no ingested clip: the stage says so.
    assert "1 detection file(s)" in out and expected["orphans"][0] in out


def test_manifest_holds_exactly_the_valid_narrated_actions(repro):
    root, _, _, expected, _ = repro
    store = load_clips(root / "data" / "clips")
    manifest = store.manifest.set_index("clip_id")
    assert sorted(manifest.index) == sorted(expected["clips"])  # rejected/invalid/too short/broken: absent
    assert set(manifest.source) == {"ego4d"}
    for clip_id, clip in expected["clips"].items():
        row = manifest.loc[clip_id]
        assert row.video_path == clip["video"]
        assert row.start_sec == pytest.approx(clip["start_sec"])
        assert row.n_frames == clip["n_frames"] and (row.height, row.width) == tuple(expected["frame_hw"])
    rejects = pd.read_parquet(root / "data" / "clips" / "rejects.parquet")
    assert dict(zip(rejects.clip_id, rejects.reason)) == expected["rejects"]
    # Filtered actions (annotators' is_rejected / not is_valid_action) are neither clips nor rejects.
    summary = json.loads((root / "data" / "clips" / "summary.json").read_text())
    assert summary["ego4d_filtered_actions"] == expected["filtered"]


def test_ingested_frames_are_the_video_frames_the_arrays_index(repro):
    """Ingested frame t of a clip is video frame video_frames[t] (decoded here, sequentially)."""
    root, _, _, expected, _ = repro
    store = load_clips(root / "data" / "clips")
    height, width = expected["frame_hw"]
    decoded = {}
    for clip_id, clip in expected["clips"].items():
        if clip["video"] not in decoded:
            capture = cv2.VideoCapture(clip["video"])
            frames = []
            while (ok_frame := capture.read())[0]:
                rgb = cv2.cvtColor(ok_frame[1], cv2.COLOR_BGR2RGB)
                frames.append(cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32))
            capture.release()
            decoded[clip["video"]] = frames
        video = decoded[clip["video"]]
        ingested = store.frames(clip_id).astype(np.float32)
        for t, v in enumerate(clip["video_frames"]):
            errors = {d: float(np.abs(ingested[t] - video[v + d]).mean())
                      for d in (-1, 0, 1) if 0 <= v + d < len(video)}
            assert errors[0] < 0.5 and errors[0] == min(errors.values()), (clip_id, t, errors)


def test_detections_are_the_arrays_after_thresholds_matching_and_scaling(repro):
    root, _, _, expected, out = repro
    table = read_detections(root / "data" / "detections", root / "data" / "clips")
    assert sorted(table.clip_id.unique()) == sorted(expected["clips"])
    for clip_id, clip in expected["clips"].items():
        got = table[table.clip_id == clip_id].reset_index(drop=True)
        want = pd.DataFrame(clip["detections"])
        assert list(got.frame_index) == list(want.frame_index)  # frames 0 (no keys) and 1 (empty): none
        for col in ("hand_side", "contact_state", "has_object", "wrist_from_detector"):
            assert list(got[col]) == list(want[col]), (clip_id, col)
        for col in ("hand_box", "object_box", "wrist_xy"):
            np.testing.assert_allclose(np.stack(got[col]), np.stack(want[col]), atol=1e-4, err_msg=f"{clip_id} {col}")
        for col in ("hand_score", "object_score"):
            np.testing.assert_allclose(got[col], want[col], atol=1e-6, err_msg=f"{clip_id} {col}")
    summary = json.loads((root / "data" / "detections" / "summary.json").read_text())
    assert summary["detector"] == "doh_arrays"
    assert summary["skipped"] == expected["skipped"]
    assert json.loads((root / "metrics" / "detect.json").read_text())["ground_truth"] is False


def _project(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    q = np.c_[points, np.ones(len(points))] @ h.T
    return q[:, :2] / q[:, 2:]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - w * h
    return float(w * h / union) if union > 0 else 0.0


def test_labels_come_out_of_the_real_path(repro):
    root, _, _, expected, _ = repro
    labels = read_labels(root / "data" / "labels")
    assert sorted(labels.clip_id.unique()) == sorted(expected["clips"])
    for name in ("contact", "hand", "object"):
        assert labels[f"{name}_mask"].sum() > 0, name
    height, width = expected["frame_hw"]
    s = expected["frame_hw"][1] / expected["video_hw"][1]
    scale, unscale = np.diag([s, s, 1.0]), np.diag([1 / s, 1 / s, 1.0])
    hand_errors, object_ious = [], []
    for clip_id, clip in expected["clips"].items():
        rows = labels[labels.clip_id == clip_id]
        # The first contact frame and the hand: from the arrays (smoothing may shift j by a frame).
        j = int(rows.contact_frame.iloc[0])
        assert set(rows.contact_frame) == {j} and abs(j - clip["contact_frame"]) <= 1, (clip_id, j)
        assert set(rows.hand_side) == {clip["hand_side"]}
        assert rows.contact_mask.any() and (rows[rows.contact_mask].frame_index < j).all()
        # Against the true homographies (ingested pixels): the hand label of t is the detected wrist
        # at t + k projected into t, the object label the detected object box at j projected into t.
        planes = [scale @ np.asarray(p).reshape(3, 3) @ unscale for p in clip["plane_to_frame"]]
        detections = {d["frame_index"]: d for d in clip["detections"]}
        for row in rows[rows.hand_mask].itertuples():
            t, later = row.frame_index, row.frame_index + FUTURE_OFFSET
            want = _project(planes[t] @ np.linalg.inv(planes[later]), np.array([detections[later]["wrist_xy"]]))
            hand_errors.append(float(np.hypot(*(np.asarray(row.hand) - want[0] / [width, height]))))
        x1, y1, x2, y2 = detections[j]["object_box"]
        corners = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]])
        for row in rows[rows.object_mask].itertuples():
            q = _project(planes[row.frame_index] @ np.linalg.inv(planes[j]), corners)
            want = np.clip([*q.min(0), *q.max(0)], 0, [width, height, width, height]) / [width, height, width, height]
            object_ious.append(_iou(np.asarray(row.object), want))
    assert len(hand_errors) > 60 and np.median(hand_errors) < 0.01 and max(hand_errors) < 0.03, hand_errors
    assert len(object_ious) > 90 and np.median(object_ious) > 0.9 and min(object_ious) > 0.7, object_ious
    metrics = json.loads((root / "metrics" / "labels.json").read_text())
    assert metrics["clips_with_contact"] == len(expected["clips"])


def test_base_encoder_is_the_checkpoint_and_hrp_changes_only_layernorms(repro):
    root, _, inputs, _, _ = repro
    params = yaml.safe_load((root / "params.yaml").read_text())
    checkpoint = Path(params["encoder"]["checkpoint"])
    base = load_encoder(root / "models" / "base", "native")
    reference = load_encoder(checkpoint, "mae", image_size=ENCODER_IMAGE_SIZE)
    assert base.arch == reference.arch and base.image_size == ENCODER_IMAGE_SIZE
    base_state, ref_state = base.state_dict(), reference.state_dict()
    assert base_state.keys() == ref_state.keys()
    assert all(torch.equal(base_state[k], ref_state[k]) for k in ref_state)
    # Straight from the file: the same tensors, but for the interpolated position table; MAE's
    # decoder and mask token are dropped.
    raw = torch.load(checkpoint, weights_only=True)["model"]
    assert all(torch.equal(base_state[k], raw[k]) for k in base_state if k != "pos_embed")
    assert raw["pos_embed"].shape[1] == 197 and base_state["pos_embed"].shape[1] == 17
    assert read_native_metadata(root / "models" / "base")["source"]["format"] == "mae"

    hrp = load_encoder(root / "models" / "hrp", "native")
    hrp_state = hrp.state_dict()
    assert hrp_state.keys() == base_state.keys()
    changed = {k for k in base_state if not torch.equal(base_state[k], hrp_state[k])}
    norms = {k for k in base_state if k.startswith("norm.") or ".norm" in k}
    assert changed and changed <= norms, sorted(changed - norms)
    assert (root / "models" / "hrp" / "heads.safetensors").is_file()
    assert read_native_metadata(root / "models" / "hrp")["source"]["finetune_scheme"] == "layernorm"


def test_second_repro_has_nothing_to_run(repro):
    _, run, _, _, _ = repro
    out = dvc(run, "repro", "pretrain")
    assert "Running stage" not in out
    assert all(f"Stage '{s}' didn't change" in out for s in ("ingest", "detect", "extract", "base_encoder", "pretrain"))
