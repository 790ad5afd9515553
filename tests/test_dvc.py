"""Real `dvc repro` in a throwaway copy of the repository."""

import pytest

from hrp_pipeline import load_clips
from hrp_pipeline.data import read_detections
from tests.helpers import copy_repo, dvc

pytestmark = [pytest.mark.dvc, pytest.mark.slow]

TINY = {"ingest": {"synthetic": {"n_clips": 2, "frames_per_clip": 40}},
        "detect": {"workers": 1}, "extract": {"workers": 1}}  # no pool start-up for 2 clips


@pytest.fixture
def repo_copy(tmp_path):
    root = tmp_path / "repo"
    return root, copy_repo(root, TINY)


def test_repro_then_nothing_to_do_then_param_change(repo_copy):
    root, run = repo_copy
    # The human-video half of the pipeline; the robot half has its own end-to-end CLI test
    # (tests/policy/test_stages.py) and runs in `make run`.
    out = dvc(run, "repro", "extract")
    assert "Running stage 'ingest'" in out and "kept 2 clips" in out
    assert "Running stage 'detect'" in out and "cache: 0 hits, 2 misses" in out
    assert "Running stage 'extract'" in out and "quality vs ground truth" in out
    assert len(load_clips(root / "data" / "clips").manifest) == 2
    assert len(read_detections(root / "data" / "detections")) > 0
    assert "hand_box_iou_median" in dvc(run, "metrics", "show")

    out = dvc(run, "repro", "extract")
    assert all(f"Stage '{s}' didn't change" in out for s in ("ingest", "detect", "extract"))
    assert "Running stage" not in out
    assert "changed" not in dvc(run, "status", "extract")

    # One more clip: both stages re-run, and the detection cache survives `dvc repro`.
    out = dvc(run, "exp", "run", "extract", "-S", "ingest.synthetic.n_clips=3")
    assert "Running stage 'ingest'" in out and "cache: 2 hits, 1 misses" in out
    assert len(load_clips(root / "data" / "clips").manifest) == 3

    # A detector param re-runs detect only.
    out = dvc(run, "exp", "run", "extract", "-S", "detect.classical.contact_margin_px=3")
    assert "Stage 'ingest' didn't change" in out and "Running stage 'detect'" in out
