"""The detect stage through the CLI: caching, shards, workers, metrics, importers, bad input."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from hrp_pipeline.detect.pipeline import read_detections
from stages.cli import app

runner = CliRunner()


def run(*args):
    result = runner.invoke(app, [str(a) for a in args])
    return result


@pytest.fixture
def project(write_params, tmp_path):
    """A folder with params.yaml and an ingest of 3 small synthetic clips; returns a runner."""

    def setup(n_clips=3, detect=None, ingest=None):
        params = write_params({"synthetic": {"n_clips": n_clips, "frames_per_clip": 32}, **(ingest or {})},
                              detect=detect or {"detector": "classical", "workers": 1})
        result = run("ingest", "--params", params, "--out", tmp_path / "clips")
        assert result.exit_code == 0, result.output
        return params

    def detect(params, *extra, out="dets"):
        return run("detect", "--params", params, "--clips", tmp_path / "clips", "--out", tmp_path / out,
                   "--metrics", tmp_path / "metrics" / "detect.json", *extra)

    return tmp_path, setup, detect


def test_detect_writes_the_table_and_metrics(project):
    root, setup, detect = project
    result = detect(setup())
    assert result.exit_code == 0, result.output
    assert "cache: 0 hits, 3 misses" in result.output
    table = read_detections(root / "dets", root / "clips")
    assert set(table.clip_id) == {"synth-00000", "synth-00001", "synth-00002"}
    assert table.frame_index.between(0, 31).all() and table.wrist_from_detector.all()
    assert not table.hand_box.map(lambda b: np.isnan(b).any()).any()
    metrics = json.loads((root / "metrics" / "detect.json").read_text())
    for key in ("hand_box_iou_median", "contact_state_accuracy", "object_box_iou_median", "wrist_error_px_median"):
        assert isinstance(metrics[key], float), key
    assert metrics["hand_box_iou_median"] > 0.7


def test_cache_adding_one_clip_detects_exactly_one(project):
    root, setup, detect = project
    assert "0 hits, 3 misses" in detect(setup(n_clips=3)).output
    assert "3 hits, 0 misses" in detect(setup(n_clips=3)).output
    assert "3 hits, 1 misses" in detect(setup(n_clips=4)).output  # clip k does not depend on n_clips


def test_cache_follows_the_detectors_own_params_only(project):
    root, setup, detect = project
    detect(setup())
    other = {"detector": "classical", "workers": 1, "doh_arrays": {"hand_threshold": 0.9}}
    assert "3 hits, 0 misses" in detect(setup(detect=other)).output
    changed = {"detector": "classical", "workers": 1, "classical": {"contact_margin_px": 3}}
    assert "0 hits, 3 misses" in detect(setup(detect=changed)).output


def test_two_shards_together_equal_one_run_and_workers_change_nothing(project):
    root, setup, detect = project
    params = setup(n_clips=5)
    assert detect(params, out="single").exit_code == 0
    for shard in (0, 1):
        result = detect(params, "--shard-index", shard, "--num-shards", 2, out="sharded")
        assert result.exit_code == 0, result.output
    assert len(list((root / "sharded").glob("detections-shard-*-of-00002.parquet"))) == 2
    single = read_detections(root / "single", root / "clips")
    pd.testing.assert_frame_equal(read_detections(root / "sharded", root / "clips"), single)

    pooled = setup(n_clips=5, detect={"detector": "classical", "workers": 2, "cache_dir": str(root / "other-cache")})
    result = detect(pooled, out="pooled")
    assert result.exit_code == 0 and "0 hits, 5 misses" in result.output
    pd.testing.assert_frame_equal(read_detections(root / "pooled", root / "clips"), single)


def test_bad_shard_arguments(project):
    root, setup, detect = project
    result = detect(setup(), "--shard-index", 2, "--num-shards", 2)
    assert result.exit_code != 0


def test_doh_arrays_through_the_stage_with_bad_input(project):
    root, setup, detect = project
    folder = root / "doh"
    folder.mkdir()
    hand = [10, 10, 30, 40, 0.9, 3, 0.001, 1.0, 0.0, 1]  # right hand in contact, offset pointing right
    obj = [35, 10, 60, 40, 0.8, 0, 0, 0, 0, 0]
    np.savez(folder / "synth-00000.npz", hand_dets_0=np.array([hand], float), obj_dets_0=np.array([obj], float))
    np.savez(folder / "not-a-clip.npz", hand_dets_0=np.array([hand], float))
    params = setup(detect={"detector": "doh_arrays", "workers": 1, "doh_arrays": {"path": "doh"}})
    result = detect(params)
    assert result.exit_code == 0, result.output
    assert "1 detection file(s)" in result.output and "not-a-clip.npz" in result.output
    table = read_detections(root / "dets")
    assert len(table) == 1
    row = table.iloc[0]
    assert list(row.hand_box) == [10, 10, 30, 40] and row.has_object and list(row.object_box) == [35, 10, 60, 40]
    assert not row.wrist_from_detector and list(row.wrist_xy) == [20, 25]
    metrics = json.loads((root / "metrics" / "detect.json").read_text())
    assert metrics["ground_truth"] is True  # still synthetic clips: imported detections are scored too

    np.savez(folder / "synth-00001.npz", hand_dets_99=np.array([hand], float))  # the clip has 32 frames
    result = detect(params)
    assert result.exit_code == 1
    assert "synth-00001.npz" in result.output and "99" in result.output


def test_unknown_detector_is_a_clear_error(project):
    root, setup, detect = project
    result = detect(setup(detect={"detector": "yolo"}))
    assert result.exit_code == 1 and "detector must be one of classical, doh_arrays, epic_hoa" in result.output
