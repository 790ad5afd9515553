"""Temporal smoothing of per-hand tracks (Savitzky-Golay), as the paper does with 100DOH output.

Per-frame detections flicker; the label extraction smooths each hand's track over time before
looking for the first contact. Tracks have gaps (frames where the hand was not detected): each
contiguous run of frames is smoothed on its own, never across a gap.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter


def contiguous_runs(frames: np.ndarray) -> list[slice]:
    """Slices of ``frames`` (sorted, unique ints) over which the frame index increases by one."""
    frames = np.asarray(frames)
    if frames.size == 0:
        return []
    if np.any(np.diff(frames) <= 0):
        raise ValueError("frames must be strictly increasing")
    breaks = np.flatnonzero(np.diff(frames) != 1) + 1
    edges = [0, *breaks.tolist(), len(frames)]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


def _window_for(length: int, window: int, polyorder: int) -> int | None:
    """The largest odd window <= ``window`` that fits ``length`` samples and exceeds polyorder."""
    w = min(window, length)
    if w % 2 == 0:
        w -= 1
    return w if w > polyorder else None


def smooth_track(frames: np.ndarray, values: np.ndarray, window: int = 7, polyorder: int = 2) -> np.ndarray:
    """Savitzky-Golay smoothing of ``values`` (T, ...) sampled at ``frames`` (T,), run by run.

    Runs shorter than ``polyorder + 2`` frames are returned unchanged; shorter-than-window runs
    use the largest odd window that fits. ``window`` must be odd and greater than ``polyorder``.
    """
    if window % 2 == 0 or window <= polyorder:
        raise ValueError(f"window must be odd and > polyorder, got window={window}, polyorder={polyorder}")
    values = np.asarray(values, dtype=np.float64)
    if len(values) != len(frames):
        raise ValueError(f"{len(frames)} frames but {len(values)} values")
    out = values.copy()
    for run in contiguous_runs(frames):
        w = _window_for(run.stop - run.start, window, polyorder)
        if w is not None:
            out[run] = savgol_filter(values[run], w, polyorder, axis=0, mode="interp")
    return out


def smooth_contact(frames: np.ndarray, in_contact: np.ndarray, window: int = 7, polyorder: int = 2) -> np.ndarray:
    """Smoothed boolean contact indicator: the Savitzky-Golay-filtered 0/1 track, >= 0.5.

    A one-frame flicker inside a long stretch of the opposite state is removed; a real change
    of state stays at the same frame.
    """
    smoothed = smooth_track(frames, np.asarray(in_contact, dtype=np.float64), window, polyorder)
    return smoothed >= 0.5


def track_outliers(frames: np.ndarray, values: np.ndarray, max_deviation: float, window: int = 7) -> np.ndarray:
    """(T,) bool: samples farther than ``max_deviation`` from the median of their neighbours.

    The neighbours of a sample are the samples of its run within ``window // 2`` frames of it
    (itself included); runs of fewer than 3 samples have no outliers. A detector's one-frame
    mistake (a wrist on a strip of table) is then dropped before smoothing rather than smeared
    over its neighbours by the Savitzky-Golay filter.
    """
    values = np.asarray(values, dtype=np.float64).reshape(len(frames), -1)
    frames = np.asarray(frames)
    out = np.zeros(len(frames), bool)
    half = window // 2
    for run in contiguous_runs(frames):
        n = run.stop - run.start
        if n < 3:
            continue
        v = values[run]
        for i in range(n):
            lo, hi = max(0, i - half), min(n, i + half + 1)
            median = np.median(v[lo:hi], axis=0)
            out[run.start + i] = float(np.linalg.norm(v[i] - median)) > max_deviation
    return out
