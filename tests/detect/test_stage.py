"""The detect stage through the CLI: caching, shards, workers, metrics, importers, bad input."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from hrp_pipeline.data import read_detections
from stages.cli import app

runner = CliRunner()


def run(*args):
    result = runner.invoke(app, [str(a) for a in args])
    return result


@pytest.fixture
def project(write_params, tmp_path):
    """A folder with params.yaml and an ingest of 3 small synthetic clips; returns a runner."""

    def setup(n_clips=3, detect=None, ingest=None):
        # 16 frames with a label horizon of 8: the shortest clips ingest keeps, so the stages stay quick.
        params = write_params({"synthetic": {"n_clips": n_clips, "frames_per_clip": 16, "style": "procedural"}, **(ingest or {})},
                              detect=detect or {"detector": "classical", "workers": 1}, future_offset=8)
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
    assert table.frame_index.between(0, 15).all() and table.wrist_from_detector.all()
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
    assert "2 of 3 clips have no detection file" in result.output  # said, not silent
    table = read_detections(root / "dets")
    assert len(table) == 1
    row = table.iloc[0]
    assert list(row.hand_box) == [10, 10, 30, 40] and row.has_object and list(row.object_box) == [35, 10, 60, 40]
    assert not row.wrist_from_detector and list(row.wrist_xy) == [20, 25]
    metrics = json.loads((root / "metrics" / "detect.json").read_text())
    assert metrics["ground_truth"] is True  # still synthetic clips: imported detections are scored too

    np.savez(folder / "synth-00001.npz", hand_dets_99=np.array([hand], float))  # the clip has 16 frames
    result = detect(params)
    assert result.exit_code == 1
    assert "synth-00001.npz" in result.output and "99" in result.output

    # A folder that holds no clip's file (the wrong folder): one line, before work, not an empty success.
    (root / "other").mkdir()
    wrong = setup(detect={"detector": "doh_arrays", "workers": 1, "doh_arrays": {"path": "other"}})
    result = detect(wrong, out="dets-wrong")
    assert result.exit_code == 1 and "no ingested clip has a detection file in" in result.output, result.output
    assert not (root / "dets-wrong").exists()


def test_unknown_detector_is_a_clear_error(project):
    root, setup, detect = project
    result = detect(setup(detect={"detector": "yolo"}))
    assert result.exit_code == 1 and "detector must be one of classical, doh, doh_arrays, epic_hoa" in result.output


def test_epic_hoa_through_ingest_and_detect(write_video, write_params, tmp_path):
    from tests.detect.test_epic_hoa import frame, hand, obj
    from tests.detect.test_epic_hoa import write_video as write_epic

    write_video(tmp_path / "videos" / "P01_01.mp4", n_frames=60, fps=30)  # 2 s -> 20 frames at 10 fps
    # Ingested frame t is video frame floor(t / 10 * 30) + 1 = 3 t + 1: put a detection at t = 2.
    contact = frame("P01_01", 7, hands=[hand((0.1, 0.25, 0.3, 0.75), state=3, offset=(0.4, 0.0))],
                    objects=[obj((0.45, 0.25, 0.55, 0.75)), obj((0.8, 0.1, 0.9, 0.2), score=0.3)])
    write_epic(tmp_path / "epic", "P01_01", 60, {7: contact})
    params = write_params({"source": "video_dir", "fps": 10, "frame_size": [64, 96],
                           "video_dir": {"path": "videos"}}, future_offset=10,
                          detect={"detector": "epic_hoa", "workers": 1,
                                  "epic_hoa": {"path": "epic", "video_fps": 30.0}})
    assert runner.invoke(app, ["ingest", "--params", str(params), "--out", str(tmp_path / "clips")]).exit_code == 0
    result = run("detect", "--params", params, "--clips", tmp_path / "clips", "--out", tmp_path / "dets",
                 "--metrics", tmp_path / "m.json")
    assert result.exit_code == 0, result.output
    table = read_detections(tmp_path / "dets")
    assert len(table) == 1
    row = table.iloc[0]
    assert row.clip_id == "P01_01" and row.frame_index == 2 and row.contact_state == 3
    np.testing.assert_allclose(row.hand_box, [9.6, 16, 28.8, 48], atol=1e-4)  # normalised x 96 / 64
    assert row.has_object
    np.testing.assert_allclose(row.object_box, [43.2, 16, 52.8, 48], atol=1e-4)
    assert json.loads((tmp_path / "m.json").read_text())["ground_truth"] is False


def test_a_skin_coloured_scene_warns_and_strict_fails(write_params, tmp_path):
    """A real photo of coffee on wood in warm light, panned: the colour boxes call it all skin.

    The classical detector must say it cannot tell (every frame dropped as implausible, a
    warning), never pass the frame on as a hand; ``--strict`` turns the warning into exit 1.
    """
    import cv2
    import skimage.data

    photo = cv2.cvtColor(skimage.data.coffee(), cv2.COLOR_RGB2BGR)
    path = tmp_path / "videos" / "coffee.mp4"
    path.parent.mkdir()
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (128, 96))
    for i in range(40):
        writer.write(np.ascontiguousarray(cv2.resize(photo[40 + i:340 + i, 60 + 2 * i:460 + 2 * i], (128, 96))))
    writer.release()
    params = write_params({"source": "video_dir", "video_dir": {"path": str(path.parent), "clips_csv": ""},
                           "frame_size": [96, 128]}, future_offset=10, detect={"detector": "classical", "workers": 1})
    assert run("ingest", "--params", params, "--out", tmp_path / "clips").exit_code == 0
    args = ["detect", "--params", params, "--clips", tmp_path / "clips", "--out", tmp_path / "dets",
            "--metrics", tmp_path / "detect.json"]
    result = run(*args)
    assert result.exit_code == 0, result.output
    assert "WARNING" in result.output and "implausible" in result.output
    assert read_detections(tmp_path / "dets").empty
    metrics = json.loads((tmp_path / "detect.json").read_text())
    assert metrics["implausible_frame_share"] == 1.0
    assert metrics["implausible_clips"] == {"coffee": 40}
    strict = run(*args, "--strict")
    assert strict.exit_code == 1 and "--strict" in strict.output


def test_any_detectors_huge_hand_box_is_dropped_and_counted():
    from hrp_pipeline.detect.pipeline import drop_implausible
    from hrp_pipeline.detect.types import RIGHT, ClipDetections, HandDetection

    hands = [HandDetection(0, RIGHT, (0, 0, 127, 90), 0.9, 0), HandDetection(1, RIGHT, (10, 10, 40, 40), 0.9, 0)]
    kept = drop_implausible(ClipDetections("c", hands), (96, 128), max_hand_box_share=0.5)
    assert kept.hands == hands[1:]
    assert kept.skipped == {"implausible_hand_box": 1}


def test_truth_detector_writes_the_ground_truth_as_detections(project):
    """detector truth (a reference): the detections are the synthetic ground truth, so their
    accuracy against it is perfect."""
    root, setup, detect = project
    result = detect(setup(detect={"detector": "truth", "workers": 1}))
    assert result.exit_code == 0, result.output
    metrics = json.loads((root / "metrics" / "detect.json").read_text())
    assert metrics["hand_box_iou_median"] == pytest.approx(1.0) and metrics["contact_state_accuracy"] == 1.0
    assert metrics["wrist_error_px_median"] == pytest.approx(0.0, abs=1e-3)
    table = read_detections(root / "dets", root / "clips")
    assert table.groupby("clip_id").frame_index.nunique().eq(16).all()  # one hand in every frame


def test_truth_detector_refuses_a_video_source_in_one_line(project, write_video, write_params):
    root, _, detect = project
    write_video(root / "videos" / "a.mp4", n_frames=40, fps=10.0, size=(64, 64))
    params = write_params({"source": "video_dir", "video_dir": {"path": str(root / "videos"), "clips_csv": ""},
                           "fps": 10}, detect={"detector": "truth", "workers": 1})
    assert run("ingest", "--params", params, "--out", root / "clips").exit_code == 0
    result = detect(params)
    assert result.exit_code == 1 and "Traceback" not in result.output
    line = result.output.strip().splitlines()[-1]
    assert line.startswith("error: ") and "detector 'truth'" in line and "video_dir" in line
    assert not (root / "dets").exists()


def test_the_cache_key_follows_the_code_each_detector_runs():
    """No version is bumped by hand: a detector's code version is the source of what its module
    imports (the rule tests/test_stage_deps.py checks on a small package), so an edit to a helper
    it runs (classical's skin model) is a new key, and an edit to another detector is not."""
    from hrp_pipeline.detect.classical import ClassicalDetector
    from hrp_pipeline.detect.doh_detector import DohDetector
    from hrp_pipeline.detect.truth import TruthDetector
    from hrp_pipeline.hashing import code_fingerprint
    from hrp_pipeline.imports import import_closure

    def runs(detector):
        return import_closure(detector.__module__.replace(".", "/") + ".py")

    assert {"hrp_pipeline/vision/skin.py", "hrp_pipeline/vision/skin_model.py", "hrp_pipeline/detect/seeds.py"} <= runs(
        ClassicalDetector)
    assert "hrp_pipeline/detect/doh_net/model.py" in runs(DohDetector)
    assert "hrp_pipeline/detect/classical.py" not in runs(TruthDetector) | runs(DohDetector)
    versions = {code_fingerprint(d.__module__, d.libraries) for d in (ClassicalDetector, DohDetector, TruthDetector)}
    assert len(versions) == 3


def test_a_detectors_key_names_the_libraries_its_code_computes_with():
    """OpenCV's and torch's versions can move pixels and scores: a detector whose code imports
    one of them names it in ``libraries`` (its key), and one that does not leaves it out (so a
    torch upgrade keeps classical's cached detections); working out classical's key imports no
    torch (about 2.4 s on a 2-core CPU)."""
    import subprocess
    import sys

    from hrp_pipeline.detect.base import Detector
    from hrp_pipeline.detect.classical import ClassicalDetector
    from hrp_pipeline.detect.doh_arrays import DohArraysDetector
    from hrp_pipeline.detect.epic_hoa import EpicHoaDetector
    from hrp_pipeline.detect.doh_detector import DohDetector
    from hrp_pipeline.detect.truth import TruthDetector
    from hrp_pipeline.imports import ROOT, import_closure, imported_modules

    def computes_with(detector):
        # hashing.py imports torch for the key itself (the CPU path), not for detections.
        files = import_closure(detector.__module__.replace(".", "/") + ".py") - {"hrp_pipeline/hashing.py"}
        tops = {name.split(".")[0] for f in files for name in imported_modules(ROOT / f)}
        return {dist for top, dist in (("cv2", "opencv-python-headless"), ("torch", "torch")) if top in tops}

    detectors = (ClassicalDetector, DohDetector, TruthDetector, DohArraysDetector, EpicHoaDetector)
    assert set(Detector.__subclasses__()) == set(detectors)
    for detector in detectors:
        assert computes_with(detector) == set(detector.libraries) - {"numpy"}, detector.name
    assert "opencv-python-headless" in ClassicalDetector.libraries and "torch" in DohDetector.libraries
    code = ("import sys; from hrp_pipeline.detect.classical import ClassicalDetector, ClassicalConfig; "
            "ClassicalDetector(ClassicalConfig()).code_version; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False"]


def test_the_importers_name_their_own_path_param_when_it_is_no_folder(tmp_path):
    from hrp_pipeline.detect.doh import DetectionInputError
    from hrp_pipeline.detect.doh_arrays import DohArraysConfig, DohArraysDetector

    with pytest.raises(DetectionInputError, match=r"^detect\.doh_arrays\.path .* is not a folder"):
        DohArraysDetector(DohArraysConfig(), tmp_path / "missing").check_inputs([])
