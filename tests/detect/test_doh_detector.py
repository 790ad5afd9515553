"""``detect.detector: doh`` through the stage: the 100DOH network on ingested frames, its saved
arrays re-imported by ``doh_arrays``, the cache key, and the errors a user meets first.

The checkpoint is the public layout (``{'model': state_dict, 'pooling_mode': 'align'}``) with
random weights; the class bias is planted so that every RoI scores about 0.47 for hand and for
object, and the thresholds (0.3) keep some of each. What this cannot show: that the public
weights find real hands (no download here); the network's arithmetic is checked against
hand-worked arrays in ``test_doh_net_model.py``.
"""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from hrp_pipeline.config import Params
from hrp_pipeline.detect.config import DetectConfig
from hrp_pipeline.detect.doh_detector import DohConfig
from hrp_pipeline.data import read_detections
from tests.detect.test_stage import project  # noqa: F401 - the stage fixture

pytestmark = pytest.mark.slow  # a ResNet-101 forward per frame (small frames: seconds in all)


def write_checkpoint(path, seed=0):
    from hrp_pipeline.detect.doh_net import HandObjectNet

    torch.manual_seed(seed)
    net = HandObjectNet()
    with torch.no_grad():
        net.RCNN_cls_score.weight.mul_(0.01)
        net.RCNN_cls_score.bias.copy_(torch.tensor([-1.0, 1.0, 1.0]))  # background, object, hand
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": net.state_dict(), "pooling_mode": "align", "epoch": 8}, path)
    return path


def short(n_clips):
    """Ingest overrides: ``n_clips`` procedural clips of 16 frames (the fewest the project's label
    horizon of 8 allows)."""
    return {"synthetic": {"n_clips": n_clips, "frames_per_clip": 16, "style": "procedural"}}


def doh_params(**overrides):
    doh = {"checkpoint": "models/doh.pth", "device": "cpu", "batch_size": 3, "scale": 64, "max_size": 64, "rois": 3,
           "hand_threshold": 0.3, "object_threshold": 0.3, **overrides}
    return {"detector": "doh", "workers": 1, "doh": doh}


def test_doh_then_doh_arrays_on_its_saved_arrays_give_the_same_detections(project):
    root, setup, detect = project
    write_checkpoint(root / "models" / "doh.pth")
    params = setup(ingest=short(1), detect=doh_params(save_arrays="doh-arrays"))
    result = detect(params, out="by-model")
    assert result.exit_code == 0, result.output
    table = read_detections(root / "by-model", root / "clips")
    assert len(table) > 0 and table.has_object.any()
    assert not table.wrist_from_detector.any()  # no wrist files: hand-box centres (docs/detections.md)
    saved = sorted(p.name for p in (root / "doh-arrays").glob("*.npz"))
    assert saved == ["synth-00000.npz"]
    with np.load(root / "doh-arrays" / "synth-00000.npz") as arrays:
        assert list(arrays["image_size"]) == [128, 128]
        rows = arrays["hand_dets_0"]
    assert rows.shape[1] == 10 and (rows[:, 4] > 0.3).all()

    imported = setup(ingest=short(1), detect={"detector": "doh_arrays", "workers": 1,
                                         "doh_arrays": {"path": "doh-arrays", "hand_threshold": 0.3,
                                                        "object_threshold": 0.3}})
    assert detect(imported, out="by-import").exit_code == 0
    pd.testing.assert_frame_equal(read_detections(root / "by-import", root / "clips"), table)
    metrics = json.loads((root / "metrics" / "detect.json").read_text())
    assert metrics["ground_truth"] is True


def test_doh_cache_key_follows_the_checkpoint_bytes_and_the_params_that_change_the_output(tmp_path):
    from hrp_pipeline.detect.base import ClipInfo
    from hrp_pipeline.detect.cache import cache_key
    from hrp_pipeline.detect.doh_detector import DohDetector

    checkpoint = write_checkpoint(tmp_path / "doh.pth", seed=0)
    clip = ClipInfo("c", "abc", 32, (128, 128), None, 0.0, 10.0)

    def key(**overrides):
        config = DohConfig(**{**doh_params()["doh"], "checkpoint": str(checkpoint), **overrides})
        return cache_key(DohDetector(config), clip)

    reference = key()
    assert key(batch_size=1) == key(device="auto") == reference  # float rounding only
    for changed in ({"hand_threshold": 0.4}, {"rois": 7}, {"scale": 80}, {"autocast": "bf16"}):
        assert key(**changed) != reference, changed
    write_checkpoint(checkpoint, seed=1)  # other weights under the same name
    assert key() != reference


def test_a_missing_checkpoint_says_where_to_get_it(project):
    root, setup, detect = project
    result = detect(setup(ingest=short(1), detect=doh_params(checkpoint="models/nowhere.pth")))
    assert result.exit_code == 1
    assert "nowhere.pth" in result.output and "ddshan/hand_object_detector" in result.output


@pytest.mark.parametrize("bad, message", [
    ({"device": "tpu"}, "device must be one of"),
    ({"autocast": "int8"}, "autocast must be one of"),
    ({"batch_size": 0}, "batch_size must be >= 1"),
    ({"hand_threshold": 1.5}, "hand_threshold must be in [0, 1]"),
    ({"checkpoint": ""}, "checkpoint must not be empty"),
])
def test_doh_config_errors(bad, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        DohConfig(**bad)


def test_the_detector_is_registered_and_reads_its_params():
    config = DetectConfig.from_params(Params.of({"detect": doh_params()}))
    assert config.detector == "doh" and config.doh.scale == 64 and config.doh.batch_size == 3
