"""Raw video to labels with the paper's detector: the Ego4D-layout videos of tests/realdata.py,
`detect.detector: doh` on a checkpoint in the public 100DOH layout, through a real
`dvc repro extract` (ingest -> detect -> extract) in a throwaway copy of the repository.

The weights are random with a planted class bias (see tests/detect/test_doh_detector.py), so
this shows the path runs and what it writes, not that the public weights find these hands.
"""

import json

import numpy as np
import pytest

from hrp_pipeline import load_clips
from hrp_pipeline.data import read_detections
from hrp_pipeline.data import read_labels
from tests.detect.test_doh_detector import write_checkpoint
from tests.helpers import copy_repo, dvc
from tests.realdata import write_real_data

pytestmark = [pytest.mark.dvc, pytest.mark.slow]


@pytest.fixture(scope="module")
def repro(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("realdata-doh")
    root, inputs = tmp / "repo", tmp / "inputs"
    overrides = write_real_data(inputs)
    checkpoint = write_checkpoint(inputs / "doh" / "faster_rcnn_1_8_132028.pth")
    overrides["detect"] = {"detector": "doh", "workers": 1, "doh": {
        "checkpoint": str(checkpoint), "device": "cpu", "batch_size": 4, "scale": 64, "max_size": 64,
        "rois": 3, "hand_threshold": 0.3, "object_threshold": 0.3, "save_arrays": str(tmp / "arrays")}}
    run = copy_repo(root, overrides)
    out = dvc(run, "repro", "extract")
    return root, run, tmp, out


def test_raw_video_to_labels_with_the_doh_detector(repro):
    root, run, tmp, out = repro
    for stage in ("ingest", "detect", "extract"):
        assert f"Running stage '{stage}'" in out
    summary = json.loads((root / "data" / "detections" / "summary.json").read_text())
    assert summary["detector"] == "doh"
    table = read_detections(root / "data" / "detections", root / "data" / "clips")
    assert len(table) > 0 and table.has_object.any()
    n_clips = len(load_clips(root / "data" / "clips").manifest)
    assert len(list((tmp / "arrays").rglob("*.npz"))) == n_clips  # one file per clip, rows or not
    labels = read_labels(root / "data" / "labels")
    assert len(labels) > 0 and labels.hand_mask.any()
    hands = np.stack(labels.hand[labels.hand_mask].to_numpy())
    assert np.isfinite(hands).all() and ((hands >= 0) & (hands <= 1)).all()


def test_second_repro_has_nothing_to_run(repro):
    _, run, _, _ = repro
    out = dvc(run, "repro", "extract")
    assert "Running stage" not in out
