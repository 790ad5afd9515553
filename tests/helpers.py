"""Small helpers the tests share (fixtures are in conftest.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def video_frame(index: int, width: int, height: int) -> np.ndarray:
    """A BGR frame whose content identifies its index: brightness ramp plus a moving bar."""
    frame = np.full((height, width, 3), (index * 3) % 200 + 20, np.uint8)
    x = (index * 2) % width
    frame[:, x : x + 3] = (0, 0, 255)
    return frame


def truncate(path: Path, keep: float = 0.5) -> Path:
    data = Path(path).read_bytes()
    Path(path).write_bytes(data[: int(len(data) * keep)])
    return path
