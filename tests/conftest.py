"""Shared fixtures: videos written with cv2.VideoWriter, params files, a small synthetic config."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import cv2
import pytest
import yaml

from tests.helpers import video_frame

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def write_video():
    """Factory: write ``n_frames`` at ``fps`` to ``path`` (codec from the suffix) and return it."""

    def write(path: Path, n_frames: int = 60, fps: float = 30.0, size: tuple[int, int] = (96, 64)) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fourcc = {".avi": "MJPG", ".mp4": "mp4v"}[path.suffix]
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
        assert writer.isOpened(), f"cannot write {path}"
        for i in range(n_frames):
            writer.write(video_frame(i, *size))
        writer.release()
        return path

    return write


@pytest.fixture
def write_params(tmp_path):
    """Factory: write a params.yaml (the repo's own, with ``ingest`` overrides) into a folder."""
    base = yaml.safe_load((REPO / "params.yaml").read_text())

    def write(ingest: dict | None = None, folder: Path | None = None, **top) -> Path:
        params = {**base, **top}
        params["ingest"] = {**base["ingest"], **(ingest or {})}
        folder = folder or tmp_path
        path = Path(folder) / "params.yaml"
        path.write_text(yaml.safe_dump(params))
        return path

    return write


@pytest.fixture(autouse=True)
def _quiet_ffmpeg(monkeypatch):
    # Corrupt-file tests make FFmpeg print to stderr; keep the test log readable.
    monkeypatch.setitem(os.environ, "OPENCV_FFMPEG_LOGLEVEL", "-8")


@pytest.fixture(autouse=True)
def _denormals_back_on():
    """DohRunner flushes denormals process-wide (a detect process's speed); a test that made one
    must not leave that on for the next test file in the same worker (hypothesis refuses floats
    then)."""
    yield
    if "torch" in sys.modules:
        sys.modules["torch"].set_flush_denormal(False)

