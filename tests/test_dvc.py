"""Real `dvc repro` in a throwaway copy of the repository."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hrp_pipeline import load_clips
from hrp_pipeline.detect.pipeline import read_detections
from tests.conftest import REPO

pytestmark = [pytest.mark.dvc, pytest.mark.slow]

COPY = ["dvc.yaml", "params.yaml", ".dvcignore", "pyproject.toml", "stages", "hrp_pipeline", ".dvc/config",
        ".dvc/.gitignore"]


@pytest.fixture
def repo_copy(tmp_path):
    root = tmp_path / "repo"
    for name in COPY:
        src, dst = REPO / name, root / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, dst)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    run = lambda *cmd: subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)  # noqa: E731
    assert run("git", "init", "-q").returncode == 0
    params = yaml.safe_load((root / "params.yaml").read_text())
    params["ingest"]["synthetic"].update(n_clips=2, frames_per_clip=40)
    params["detect"]["workers"] = params["extract"]["workers"] = 1  # no pool start-up for 2 clips
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ("git", "-c", "user.name=test", "-c", "user.email=test@example.com")
    assert run(*git, "add", "-A").returncode == 0
    assert run(*git, "commit", "-q", "-m", "copy").returncode == 0  # `dvc exp` needs a commit
    return root, run


def dvc(run, *args):
    result = run(sys.executable, "-m", "dvc", *args)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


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
