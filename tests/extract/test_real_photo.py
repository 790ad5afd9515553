"""A real photograph seen by a moving camera with a drawn hand: video_dir + doh_arrays + extract.

The scene of the real-imagery report: scikit-image's photo of a coffee cup (warm light, brown
tones that the fixed skin colour boxes accept almost everywhere) and scikit-learn's photo of a
temple in warm evening light, as the table of the realistic synthetic world, with hands of
light, medium and dark skin reaching for an object. The clips are written as mp4v videos and
ingested as a user's folder of videos; the detections are the 100DOH detector's format made
from the ground truth (correct boxes, states and offsets, plus below-threshold and distractor
rows; wrists as a hand-pose ``.wrist.npz``), so that this checks ``extract`` alone on real-photo pixels: homographies, the per-clip
skin model, forearm masking and contact points. What it cannot show: a real hand's shape and
articulation, or the noise of a real detector's boxes.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import skimage.data
from sklearn.datasets import load_sample_image
from typer.testing import CliRunner

from hrp_pipeline import contract
from hrp_pipeline.data import read_clip_qa, read_labels
from hrp_pipeline.extract.qa import label_qa
from hrp_pipeline.ingest.pipeline import append_truth_rows
from hrp_pipeline.worlds.synthetic import SyntheticConfig, generate_clip
from hrp_pipeline.vision.skin import skin_mask
from stages.cli import app
from tests.realdata import _edges, _frame_rows

HW = (128, 128)
FUTURE_OFFSET = 15
N_CLIPS = 6


def _write_video(path: Path, frames: np.ndarray) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (HW[1], HW[0]))
    assert writer.isOpened()
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()


@pytest.fixture(scope="module")
def photo_run(tmp_path_factory, request):
    import yaml

    from tests.conftest import REPO

    root = tmp_path_factory.mktemp("real_photo")
    photos = root / "photos"
    photos.mkdir()
    cv2.imwrite(str(photos / "coffee.png"), cv2.cvtColor(skimage.data.coffee(), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(photos / "china.png"), cv2.cvtColor(load_sample_image("china.jpg"), cv2.COLOR_RGB2BGR))
    config = SyntheticConfig(n_clips=N_CLIPS, frames_per_clip=48, frame_size=HW, seed=11, p_no_contact=0.0,
                             backgrounds=str(photos))
    videos, doh = root / "videos", root / "doh"
    videos.mkdir()
    doh.mkdir()
    truth = {name: [] for name in contract.GROUND_TRUTH_SCHEMA.names}
    skin_share = []
    for index in range(N_CLIPS):
        clip = generate_clip(config, index)
        _write_video(videos / f"{clip.clip_id}.mp4", clip.frames)
        skin_share.append(float(np.mean([skin_mask(f).mean() for f in clip.frames[::8]])))
        arrays, wrists = {"image_size": np.array(HW)}, {}
        t_ = clip.truth
        side = "right" if t_.hand_side else "left"
        for t in range(len(clip.frames)):
            arrays[f"hand_dets_{t}"], arrays[f"obj_dets_{t}"] = _frame_rows(
                _edges(t_.hand_box[t]), _edges(t_.object_box[t]), int(t_.contact_state[t]), int(t_.hand_side))
            wrists[f"{side}_{t}"] = np.tile([*t_.wrist_xy[t], 0.9], (21, 1)).astype(np.float32)  # joint 0: wrist
        np.savez(doh / f"{clip.clip_id}.npz", **arrays)
        np.savez(doh / f"{clip.clip_id}.wrist.npz", **wrists)
        append_truth_rows(clip.clip_id, clip.truth, truth)
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["future_offset"] = FUTURE_OFFSET
    params["ingest"].update(source="video_dir", fps=10, frame_size=list(HW),
                            video_dir={"path": str(videos), "clips_csv": ""})
    params["detect"].update(detector="doh_arrays", workers=1, cache_dir=str(root / "cache"),
                            doh_arrays={**params["detect"]["doh_arrays"], "path": str(doh)})
    params["extract"].update(workers=2)
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    runner = CliRunner()
    for stage, args in (
        ("ingest", ["--out", root / "clips"]),
        ("detect", ["--clips", root / "clips", "--out", root / "dets", "--metrics", root / "detect.json"]),
        ("extract", ["--clips", root / "clips", "--detections", root / "dets", "--out", root / "labels",
                     "--metrics", root / "labels.json", "--qa", root / "labels_qa.json", "--strict"]),
    ):
        result = runner.invoke(app, [stage, "--params", str(root / "params.yaml"), *map(str, args)])
        assert result.exit_code == 0, result.output
    return root, pd.DataFrame(truth), skin_share


def test_the_photos_are_the_hard_case(photo_run):
    """The fixed colour boxes call most of these frames skin: the failure the issue reported."""
    _, truth, skin_share = photo_run
    assert np.median(skin_share) > 0.5, skin_share
    assert set(truth.skin_band) >= {"light", "dark"}


def test_homographies_keep_their_background(photo_run):
    root, _, _ = photo_run
    clips = read_clip_qa(root / "labels")
    assert len(clips) == N_CLIPS
    assert clips.homography_share.min() >= 0.9, clips[["clip_id", "homography_share", "reason"]]
    assert (clips.forearm_mask_implausible == 0).all()
    counts = json.loads((root / "labels.json").read_text())
    assert counts["homography_share"] >= 0.95 and counts["warnings"] == []


def test_labels_meet_the_qa_targets_on_real_photos(photo_run):
    root, truth, _ = photo_run
    labels = read_labels(root / "labels")
    qa = label_qa(labels, truth, HW, FUTURE_OFFSET, [])
    assert qa["wrist_error_frac_median"] <= 0.02, qa
    assert qa["object_iou_median"] >= 0.8, qa
    assert qa["contact_error_frac_median"] <= 0.03, qa
    assert qa["n_contact_labels"] >= 20 and qa["false_contact_labels"] == 0
    assert qa["hand_label_coverage"] >= 0.8, qa
