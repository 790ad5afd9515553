"""Contact points at the contact frame, and the contact label: GMM means in a canonical order.

Following the public label-extraction code (docs/reference.md section 4): the contact points are the
skin pixels on the hand's exterior (the outline of the largest skin region in the hand box) that
lie inside the hand box ∩ active-object box; when the outline gives too few, every skin pixel
in the intersection is used instead.
"""

from __future__ import annotations

import cv2
import numpy as np

from hrp_pipeline.vision.skin import skin_mask


def _int_box(box, hw: tuple[int, int]) -> tuple[int, int, int, int] | None:
    h, w = hw
    x1, y1, x2, y2 = (float(v) for v in box)
    x1, y1 = max(0, int(np.floor(x1))), max(0, int(np.floor(y1)))
    x2, y2 = min(w - 1, int(np.ceil(x2))), min(h - 1, int(np.ceil(y2)))
    return (x1, y1, x2, y2) if x2 >= x1 and y2 >= y1 else None


def contact_points(frame: np.ndarray, hand_box, object_box, min_points: int = 10,
                   skin: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) float64 pixel (x, y) of hand-exterior skin pixels inside hand box ∩ object box."""
    hw = frame.shape[:2]
    hand = _int_box(hand_box, hw)
    inter = _int_box((max(hand_box[0], object_box[0]), max(hand_box[1], object_box[1]),
                      min(hand_box[2], object_box[2]), min(hand_box[3], object_box[3])), hw)
    if hand is None or inter is None:
        return np.empty((0, 2))
    skin = skin_mask(frame) if skin is None else skin
    hx1, hy1, hx2, hy2 = hand
    region = skin[hy1 : hy2 + 1, hx1 : hx2 + 1].astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(region, connectivity=8)
    if n <= 1:
        return np.empty((0, 2))
    largest = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    contours, _ = cv2.findContours(largest, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    outline = np.concatenate([c.reshape(-1, 2) for c in contours]) + [hx1, hy1]
    ix1, iy1, ix2, iy2 = inter
    inside = (outline[:, 0] >= ix1) & (outline[:, 0] <= ix2) & (outline[:, 1] >= iy1) & (outline[:, 1] <= iy2)
    points = np.unique(outline[inside], axis=0)
    if len(points) < min_points:  # fall back to every skin pixel of the intersection
        ys, xs = np.nonzero(skin[iy1 : iy2 + 1, ix1 : ix2 + 1])
        points = np.stack([xs + ix1, ys + iy1], axis=1)
    return points.astype(np.float64)


def canonical_order(means: np.ndarray) -> np.ndarray:
    """Means sorted by x, then y: a fixed order, so that the label is a function of the points."""
    means = np.asarray(means, dtype=np.float64)
    return means[np.lexsort((means[:, 1], means[:, 0]))]


#: The GMM of the contact label: full covariances, this much added to their diagonals (px^2),
#: EM until the mean log-likelihood changes by less than ``_TOL``, at most ``_MAX_ITER`` rounds.
_REG_COVAR, _TOL, _MAX_ITER = 1e-3, 1e-3, 100
_LOG_2PI = float(np.log(2 * np.pi))


def contact_means(points: np.ndarray, modes: int = 5, seed: int = 0) -> np.ndarray | None:
    """The ``modes`` GMM means of ``points`` (N, 2) in canonical order, or None if too few points.

    Needs at least ``modes`` distinct points. Fitting is deterministic for a given ``seed``.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0 or len(np.unique(points, axis=0)) < modes:
        return None
    return canonical_order(gmm_means(points, modes, seed))


def gmm_means(X: np.ndarray, modes: int, seed: int) -> np.ndarray:
    """Means of a ``modes``-component, full-covariance Gaussian mixture fitted to 2-D points by EM.

    scikit-learn's ``GaussianMixture(modes, covariance_type="full", reg_covar=1e-3, max_iter=100,
    random_state=seed).fit(X).means_``, step for step (its k-means initialisation, the same
    M-step, E-step and stopping rule), with the 2x2 Cholesky factors written out instead of one
    LAPACK call per component per round: the same means to float64 rounding
    (tests/extract/test_contacts.py), about 7x faster on the contact labels of the default clips
    (profiled: 22 ms a fit with scikit-learn's, 3 ms with this; docs/experiments.md,
    "Extraction speed").
    """
    from sklearn.cluster import KMeans

    labels = KMeans(n_clusters=modes, n_init=1, random_state=np.random.RandomState(seed)).fit(X).labels_
    resp = np.zeros((len(X), modes))
    resp[np.arange(len(X)), labels] = 1
    weights, means, precisions = _m_step(X, resp)
    weights /= len(X)
    lower_bound = -np.inf
    for _ in range(_MAX_ITER):
        previous = lower_bound
        weighted = _log_gaussians(X, means, precisions) + np.log(weights)
        top = weighted.max(axis=1)
        log_norm = np.log(np.exp(weighted - top[:, None]).sum(axis=1)) + top
        weights, means, precisions = _m_step(X, np.exp(weighted - log_norm[:, None]))
        weights /= weights.sum()
        lower_bound = float(np.mean(log_norm))
        if abs(lower_bound - previous) < _TOL:
            break
    return means


def _m_step(X: np.ndarray, resp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Component weights (unnormalised), means and precision Cholesky factors from ``resp``."""
    nk = resp.sum(axis=0) + 10 * np.finfo(resp.dtype).eps
    means = resp.T @ X / nk[:, None]
    diff = X[None, :, :] - means[:, None, :]  # (K, N, 2)
    cov = np.einsum("kn,kni,knj->kij", resp.T, diff, diff) / nk[:, None, None]
    cov[:, 0, 0] += _REG_COVAR
    cov[:, 1, 1] += _REG_COVAR
    # cov = L L^T with L = [[a, 0], [b, c]]; the precision factor is inv(L)^T = [[1/a, -b/(a c)], [0, 1/c]].
    a = np.sqrt(cov[:, 0, 0])
    b = cov[:, 1, 0] / a
    c2 = cov[:, 1, 1] - b * b
    if not (np.all(cov[:, 0, 0] > 0) and np.all(c2 > 0)):
        raise ValueError("a GMM component has an ill-defined covariance")
    c = np.sqrt(c2)
    precisions = np.zeros_like(cov)
    precisions[:, 0, 0] = 1 / a
    precisions[:, 0, 1] = -b / a / c
    precisions[:, 1, 1] = 1 / c
    return nk, means, precisions


def _log_gaussians(X: np.ndarray, means: np.ndarray, precisions: np.ndarray) -> np.ndarray:
    """(N, K) log density of each point under each component."""
    log_det = np.log(precisions[:, 0, 0]) + np.log(precisions[:, 1, 1])
    y = np.einsum("ni,kij->nkj", X, precisions) - np.einsum("ki,kij->kj", means, precisions)[None]
    return -0.5 * (2 * _LOG_2PI + np.square(y).sum(axis=2)) + log_det
