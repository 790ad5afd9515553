"""Projecting points and boxes with a homography, and telling a plausible camera motion from a bad fit.

Pure maths on 3x3 float64 arrays ``H_{a->b}`` acting on column vectors ``(x, y, 1)`` of frame
``a`` (pixel centres at integers; boxes ``(x1, y1, x2, y2)``); :mod:`hrp_pipeline.extract.homography`
estimates them, :mod:`hrp_pipeline.extract.labels` and :mod:`hrp_pipeline.extract.qa` project with them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["is_plausible", "project_box", "project_points"]

#: A projected point whose homogeneous ``w`` is at most this lies at (or beyond) infinity.
_W_EPS_POINTS = 1e-9
#: :func:`is_plausible`: a frame corner with ``w`` at most this is (nearly) at infinity.
_W_EPS_CORNERS = 1e-6
#: :func:`is_plausible`: allowed ratio of the mapped frame's area to the frame's area.
_AREA_RATIO = (0.25, 4.0)


def _homogeneous(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points, np.ones((len(points), 1))], axis=1)


def _normalised(H: np.ndarray) -> np.ndarray:
    """``H`` scaled so that ``H[2, 2] = 1`` (unchanged when ``H[2, 2]`` is 0)."""
    H = np.asarray(H, dtype=np.float64)
    return H / H[2, 2] if H[2, 2] != 0 else H.copy()


def _check_h(H: np.ndarray) -> np.ndarray:
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3):
        raise ValueError(f"a homography must be 3x3, got shape {H.shape}")
    return H


def project_points(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map ``points`` (N, 2) through ``H``; (N, 2) float64.

    ``H`` is taken up to scale (normalised to ``H[2, 2] = 1`` when that entry is non-zero).
    Points that map to ``w <= 1e-9`` (at or beyond infinity) come out NaN, as do NaN inputs:
    the caller masks them.
    """
    H = _normalised(_check_h(H))
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {points.shape}")
    mapped = _homogeneous(points) @ H.T
    w = mapped[:, 2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = mapped[:, :2] / w
    out[~(w[:, 0] > _W_EPS_POINTS)] = np.nan
    return out


def _box_corners(box: np.ndarray) -> np.ndarray:
    x1, y1, x2, y2 = box
    return np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], dtype=np.float64)


def project_box(H: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The axis-aligned box (4,) ``x1, y1, x2, y2`` around the 4 projected corners of ``box``.

    All NaN when any corner maps to infinity (or the box holds a NaN).
    """
    box = np.asarray(box, dtype=np.float64)
    if box.shape != (4,):
        raise ValueError(f"box must have shape (4,), got {box.shape}")
    corners = project_points(H, _box_corners(box))
    if np.isnan(corners).any():
        return np.full(4, np.nan)
    return np.concatenate([corners.min(axis=0), corners.max(axis=0)])


def _frame_corners(frame_hw: tuple[int, int]) -> np.ndarray:
    """The centres of a frame's corner pixels, clockwise on screen (y down) from the top left."""
    height, width = frame_hw
    return _box_corners(np.array([0.0, 0.0, width - 1.0, height - 1.0]))


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _quad_area(quad: np.ndarray) -> float:
    """Signed shoelace area of a (4, 2) polygon (positive in the frame corners' own order)."""
    return 0.5 * float(np.sum(_cross(quad, np.roll(quad, -1, axis=0))))


def is_plausible(H: np.ndarray | None, frame_hw: tuple[int, int]) -> bool:
    """Whether ``H`` could be a frame-to-frame camera motion of a ``frame_hw`` frame.

    Requires: finite entries; ``det > 0`` once normalised to ``H[2, 2] = 1`` (no mirror flip);
    every frame corner mapping to ``w > 1e-6`` (none at or beyond infinity); the mapped
    corners forming a convex quadrilateral in the original orientation (no fold, no twist);
    and its area within ``[0.25, 4]`` times the frame's. Rejects rank-deficient fits (e.g.
    from collinear matches), flips and extreme zooms.
    """
    if H is None:
        return False
    H = _check_h(H)
    if not np.all(np.isfinite(H)):
        return False
    scale = float(np.abs(H).max())
    # H[2, 2] is the w of the top-left corner (0, 0): non-positive or tiny puts it at infinity.
    if scale == 0 or not abs(H[2, 2]) > _W_EPS_CORNERS * scale:
        return False
    H = H / H[2, 2]
    if not np.linalg.det(H) > 0:
        return False
    corners = _homogeneous(_frame_corners(frame_hw)) @ H.T
    if not np.all(corners[:, 2] > _W_EPS_CORNERS):
        return False
    quad = corners[:, :2] / corners[:, 2:]
    edges = np.roll(quad, -1, axis=0) - quad
    if not np.all(_cross(edges, np.roll(edges, -1, axis=0)) > 0):
        return False
    frame_area = _quad_area(_frame_corners(frame_hw))
    ratio = _quad_area(quad) / frame_area
    return bool(_AREA_RATIO[0] <= ratio <= _AREA_RATIO[1])
