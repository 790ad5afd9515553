"""ingest -> detect -> extract through the CLI on synthetic clips, checked against the truth."""

import json

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from hrp_pipeline.pretrain.dataset import AffordanceDataset
from hrp_pipeline.data import read_labels
from stages.cli import app

runner = CliRunner()


@pytest.fixture(scope="module", params=["procedural", "realistic"])
def pipeline_run(tmp_path_factory, request):
    import yaml

    from tests.conftest import REPO

    root = tmp_path_factory.mktemp(f"extract-{request.param}")
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["future_offset"] = 15
    params["ingest"]["synthetic"].update(n_clips=4, frames_per_clip=48, style=request.param)
    params["detect"].update(workers=1, cache_dir=str(root / "cache"))
    params["extract"].update(workers=2, rows_per_shard=50)
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    p = str(root / "params.yaml")
    outputs = {}
    for stage, args in (
        ("ingest", ["--out", root / "clips"]),
        ("detect", ["--clips", root / "clips", "--out", root / "dets", "--metrics", root / "detect.json"]),
        ("extract", ["--clips", root / "clips", "--detections", root / "dets", "--out", root / "labels",
                     "--metrics", root / "labels.json", "--qa", root / "labels_qa.json"]),
    ):
        result = runner.invoke(app, [stage, "--params", p, *map(str, args)])
        assert result.exit_code == 0, result.output
        outputs[stage] = result.output
    return root, outputs, request.param


def test_label_quality_meets_the_targets(pipeline_run):
    root, outputs, style = pipeline_run
    qa = json.loads((root / "labels_qa.json").read_text())
    assert qa["ground_truth"] is True
    assert qa["homography_share"] >= 0.95
    if style == "realistic":
        # Photo tables through the classical detector (hands from seed clusters, objects from
        # colour clusters, hrp_pipeline/detect/classical.py): fewer labels, measured here on
        # these 4 clips at wrist 1.1 %, object IoU 0.89, contact 1.5 %; asserted with a margin.
        assert qa["n_hand_labels"] > 30 and qa["wrist_error_frac_median"] <= 0.02, qa
        assert qa["n_object_labels"] > 20 and qa["object_iou_median"] >= 0.75, qa
        assert qa["n_contact_labels"] > 5 and qa["contact_error_frac_median"] <= 0.03, qa
        assert qa["false_contact_labels"] == 0 and qa["false_object_labels"] == 0
        assert set(qa["by_skin_band"]) and set(qa["by_background_kind"])
        return
    assert qa["wrist_error_frac_median"] <= 0.02
    assert qa["object_iou_median"] >= 0.8
    assert qa["contact_error_frac_median"] <= 0.03
    assert qa["homography_error_px_median"] <= 1.0
    assert qa["n_samples"] > 100 and qa["n_contact_labels"] > 10 and qa["false_contact_labels"] == 0
    assert "quality vs ground truth" in outputs["extract"]


def test_shards_open_with_pandas_alone(pipeline_run):
    root, _, _ = pipeline_run
    shards = sorted((root / "labels").glob("shard-*.parquet"))
    assert len(shards) > 1 and shards[0].name == "shard-00000.parquet"
    table = pd.concat(pd.read_parquet(p) for p in shards)
    assert len(table) == json.loads((root / "labels.json").read_text())["n_samples"]
    assert {"clip_id", "frame_index", "contact", "contact_mask", "hand", "hand_mask", "object", "object_mask",
            "contact_inliers", "hand_inliers", "object_inliers"} <= set(table.columns)
    assert table.contact.map(len).eq(10).all() and table.hand.map(len).eq(2).all()
    pd.testing.assert_frame_equal(read_labels(root / "labels").reset_index(drop=True), table.reset_index(drop=True))
    counts = json.loads((root / "labels.json").read_text())
    assert counts["n_hand_labels"] == int(table.hand_mask.sum())
    assert 0 < counts["object_coverage"] <= 1


def test_dataset_gives_frames_and_labels(pipeline_run):
    root, _, _ = pipeline_run
    dataset = AffordanceDataset(root / "labels", root / "clips", image_size=64)
    labels = read_labels(root / "labels")
    assert len(dataset) == len(labels)
    item = dataset[3]
    assert item["image"].shape == (3, 64, 64) and item["image"].dtype == torch.float32
    assert 0 <= item["image"].min() and item["image"].max() <= 1
    assert item["contact"].shape == (10,) and item["hand"].shape == (2,) and item["object"].shape == (4,)
    row = labels.iloc[3]
    np.testing.assert_allclose(item["hand"].numpy(), row.hand, rtol=1e-6)
    assert item["hand_mask"].item() == float(row.hand_mask)
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=4)))
    assert batch["image"].shape == (4, 3, 64, 64) and batch["object_mask"].shape == (4,)
