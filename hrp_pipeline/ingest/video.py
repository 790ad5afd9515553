"""Decode a time interval of a video with OpenCV, sampled at a fixed rate and resized."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np


class ClipRejected(Exception):
    """A clip cannot be ingested; ``reason`` is one of ``contract.REJECT_REASONS``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def resize_frame(frame_rgb: np.ndarray, frame_size: tuple[int, int]) -> np.ndarray:
    """Resize to ``frame_size`` = (height, width); INTER_AREA when shrinking."""
    height, width = frame_size
    if frame_rgb.shape[:2] == (height, width):
        return frame_rgb
    shrinking = frame_rgb.shape[0] > height or frame_rgb.shape[1] > width
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(frame_rgb, (width, height), interpolation=interpolation)


def _open(path: Path) -> cv2.VideoCapture:
    path = Path(path)
    if not path.is_file():
        raise ClipRejected("missing_file", f"{path} does not exist")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise ClipRejected("unreadable", f"OpenCV cannot open {path} (corrupt or unsupported container)")
    return capture


def _header(capture: cv2.VideoCapture, path: Path) -> tuple[float, int]:
    fps = capture.get(cv2.CAP_PROP_FPS)
    n_frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    if not fps or not math.isfinite(fps) or fps <= 0:
        raise ClipRejected("unreadable", f"{path} reports no frame rate")
    return fps, n_frames


def decode_interval(
    path: Path,
    start_sec: float,
    end_sec: float | None,
    fps: float,
    frame_size: tuple[int, int],
) -> tuple[np.ndarray, float, float]:
    """Frames of ``[start_sec, end_sec)`` sampled at ``fps``, as (T, H, W, 3) uint8 RGB.

    ``end_sec=None`` means the whole video from ``start_sec``. Sampling takes, for each target
    time ``start + k / fps``, the first decoded frame whose timestamp reaches it. Returns the
    frames and the interval actually covered (start, end). Raises :class:`ClipRejected` for a
    missing or unreadable file, an empty interval, or a video that ends before the interval does
    (a truncated file).
    """
    if end_sec is not None and end_sec <= start_sec:
        raise ClipRejected("empty", f"interval [{start_sec:.3f}, {end_sec:.3f}) s of {path} is empty")
    capture = _open(path)
    try:
        src_fps, header_frames = _header(capture, path)
        header_end = header_frames / src_fps if header_frames > 0 else None
        stop = end_sec if end_sec is not None else header_end
        index = 0
        if start_sec > 0:
            capture.set(cv2.CAP_PROP_POS_FRAMES, int(round(start_sec * src_fps)))
            index = int(round(capture.get(cv2.CAP_PROP_POS_FRAMES)))
        frames: list[np.ndarray] = []
        next_time = start_sec
        last_time = None
        # grab() every frame, retrieve() (pixel-format conversion) only the kept ones, and resize
        # before the colour swap: at 30 -> 10 fps from 1080p this is what ingest spends its time on.
        while capture.grab():
            timestamp = index / src_fps
            index += 1
            if stop is not None and timestamp >= stop - 1e-9:
                last_time = timestamp
                break
            last_time = timestamp
            if timestamp + 1e-9 < next_time:
                continue
            ok, frame_bgr = capture.retrieve()
            if not ok:
                break
            frames.append(cv2.cvtColor(resize_frame(frame_bgr, frame_size), cv2.COLOR_BGR2RGB))
            # Skip targets this frame already covers (source slower than the target rate).
            while next_time <= timestamp + 1e-9:
                next_time += 1.0 / fps
    finally:
        capture.release()

    if not frames:
        if last_time is None and start_sec > 0:
            raise ClipRejected("truncated", f"{path} ends before the clip starts at {start_sec:.3f} s")
        raise ClipRejected("empty", f"no frames decoded from {path} in [{start_sec:.3f}, {stop}) s")
    covered_end = (last_time if last_time is not None else start_sec) + 1.0 / src_fps
    if stop is not None and covered_end < stop - max(2.0 / src_fps, 1.0 / fps):
        raise ClipRejected(
            "truncated",
            f"{path} decodes only up to {covered_end:.3f} s of the [{start_sec:.3f}, {stop:.3f}) s "
            f"clip (header: {header_frames} frames at {src_fps:g} fps): truncated or damaged file",
        )
    return np.stack(frames), start_sec, min(covered_end, stop) if stop is not None else covered_end
