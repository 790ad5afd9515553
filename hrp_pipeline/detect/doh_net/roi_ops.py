"""RoIAlign, RoIPool and greedy NMS of the public 100DOH detector, in plain torch ops.

:func:`roi_align`, :func:`roi_pool` and :func:`nms` (legacy IoU: :func:`box_iou_legacy`) follow the
public compiled kernels' semantics, vectorised over RoIs, in float32, on CPU and CUDA alike.
Design notes (each kernel's semantics and quirks, where results differ from the kernels):
docs/design.md, section hrp_pipeline/detect/doh_net/roi_ops.py.
"""

from __future__ import annotations

import numpy as np
import torch

#: Elements of the largest temporary a RoI op builds at once (chunks of RoIs are sized to it).
_CHUNK_ELEMENTS = 1 << 24


def _no_autocast(device: torch.device):
    return torch.autocast(device_type=device.type, enabled=False)


def _check_rois(features: torch.Tensor, rois: torch.Tensor) -> None:
    if features.dim() != 4:
        raise ValueError(f"features must be (B, C, H, W), got {tuple(features.shape)}")
    if rois.dim() != 2 or rois.shape[1] != 5:
        raise ValueError(f"rois must be (R, 5) rows [batch_index, x1, y1, x2, y2], got {tuple(rois.shape)}")


def _align_weights(start: torch.Tensor, size: torch.Tensor, bins: int, length: int, ratio: int) -> torch.Tensor:
    """(R, bins, length) matrix: row p averages the bilinear samples of bin p along one axis,
    each divided by this axis' grid count (the product of both axes' factors is 1 / count).
    ``ratio <= 0`` is the adaptive grid ``ceil(size / bins)`` (>= 1 since size >= 1)."""
    n = start.shape[0]
    bin_size = size / bins
    grid = torch.ceil(size / bins) if ratio <= 0 else torch.full_like(size, float(ratio))
    g_max = max(int(grid.max().item()), 1) if n else 1
    p = torch.arange(bins, device=start.device, dtype=start.dtype)[None, :, None]
    i = torch.arange(g_max, device=start.device, dtype=start.dtype)[None, None, :]
    b = bin_size[:, None, None]
    g = grid[:, None, None]
    coord = start[:, None, None] + p * b + (i + 0.5) * b / g  # (R, bins, G), the kernel's order
    valid = (i < g) & (coord >= -1.0) & (coord <= length)
    c = coord.clamp(min=0.0)
    low = torch.floor(c).long()
    at_end = low >= length - 1
    low = torch.where(at_end, torch.full_like(low, length - 1), low)
    high = torch.where(at_end, low, low + 1)
    c = torch.where(at_end, low.to(c.dtype), c)
    frac = c - low.to(c.dtype)
    scale = valid.to(c.dtype) / g
    weights = torch.zeros(n, bins, length, device=start.device, dtype=start.dtype)
    weights.scatter_add_(2, low.reshape(n, bins, -1), ((1.0 - frac) * scale).reshape(n, bins, -1))
    weights.scatter_add_(2, high.reshape(n, bins, -1), (frac * scale).reshape(n, bins, -1))
    return weights


def roi_align(
    features: torch.Tensor,
    rois: torch.Tensor,
    output_size: tuple[int, int] = (7, 7),
    spatial_scale: float = 1.0 / 16.0,
    sampling_ratio: int = 0,
) -> torch.Tensor:
    """(B, C, H, W) features, (R, 5) rois ``[batch_index, x1, y1, x2, y2]`` in image pixels ->
    (R, C, ph, pw) float32, as the public ``ROIAlign(output_size, spatial_scale, 0)``."""
    _check_rois(features, rois)
    ph, pw = output_size
    _, channels, height, width = features.shape
    out = torch.zeros(rois.shape[0], channels, ph, pw, device=features.device, dtype=torch.float32)
    if rois.shape[0] == 0:
        return out
    with _no_autocast(features.device):
        feats = features.float()
        r = rois.float()
        x1, y1, x2, y2 = (r[:, k] * spatial_scale for k in range(1, 5))
        roi_w = torch.clamp(x2 - x1, min=1.0)
        roi_h = torch.clamp(y2 - y1, min=1.0)
        wy = _align_weights(y1, roi_h, ph, height, sampling_ratio)
        wx = _align_weights(x1, roi_w, pw, width, sampling_ratio)
        batch_index = r[:, 0].long()
        per_roi = channels * height * pw + channels * ph * pw
        chunk = max(1, _CHUNK_ELEMENTS // max(per_roi, 1))
        for b in torch.unique(batch_index).tolist():
            idx = torch.nonzero(batch_index == b).flatten()
            fmap = feats[b].reshape(channels * height, width)
            for s in range(0, idx.numel(), chunk):
                sel = idx[s : s + chunk]
                n = sel.numel()
                # (C*H, W) @ (W, n*pw) -> (C, H, n, pw); then sum over H with wy
                t = (fmap @ wx[sel].reshape(n * pw, width).T).reshape(channels, height, n, pw)
                out[sel] = torch.einsum("rph,chrq->rcpq", wy[sel], t)
    return out


def _c_round(v: torch.Tensor) -> torch.Tensor:
    """C ``round``: halves away from zero (torch.round rounds halves to even)."""
    t = torch.trunc(v)
    frac = v - t  # exact in floating point
    return t + torch.where(frac.abs() >= 0.5, torch.sign(v), torch.zeros_like(v))


def roi_pool(
    features: torch.Tensor,
    rois: torch.Tensor,
    output_size: tuple[int, int] = (7, 7),
    spatial_scale: float = 1.0 / 16.0,
) -> torch.Tensor:
    """(B, C, H, W), (R, 5) -> (R, C, ph, pw) float32 max pooling, as the public CUDA RoIPool."""
    _check_rois(features, rois)
    ph, pw = output_size
    _, channels, height, width = features.shape
    n_rois = rois.shape[0]
    out = torch.zeros(n_rois, channels, ph, pw, device=features.device, dtype=torch.float32)
    if n_rois == 0:
        return out
    dev = features.device
    with _no_autocast(dev):
        feats = features.float()
        r = rois.float()
        sx, sy, ex, ey = (_c_round(r[:, k] * spatial_scale).long() for k in range(1, 5))
        roi_w = torch.clamp(ex - sx + 1, min=1).float()
        roi_h = torch.clamp(ey - sy + 1, min=1).float()

        def bins(start, size, n, length):
            p = torch.arange(n, device=dev, dtype=torch.float32)[None, :]
            bsz = (size / n)[:, None]
            lo = torch.floor(p * bsz).long() + start[:, None]
            hi = torch.ceil((p + 1) * bsz).long() + start[:, None]
            return lo.clamp(0, length), hi.clamp(0, length)

        hs, he = bins(sy, roi_h, ph, height)  # (R, ph)
        ws, we = bins(sx, roi_w, pw, width)  # (R, pw)
        kh = max(int((he - hs).max().item()), 1)
        kw = max(int((we - ws).max().item()), 1)
        rows = hs[:, :, None] + torch.arange(kh, device=dev)[None, None, :]  # (R, ph, kh)
        rows_ok = rows < he[:, :, None]
        rows = rows.clamp(max=height - 1)
        cols = ws[:, :, None] + torch.arange(kw, device=dev)[None, None, :]  # (R, pw, kw)
        cols_ok = cols < we[:, :, None]
        cols = cols.clamp(max=width - 1)
        empty = (he <= hs)[:, :, None] | (we <= ws)[:, None, :]  # (R, ph, pw)
        batch_index = r[:, 0].long()
        neg = torch.tensor(float("-inf"), device=dev)
        chunk = max(1, _CHUNK_ELEMENTS // (ph * kh * channels * width))
        for s in range(0, n_rois, chunk):
            sl = slice(s, s + chunk)
            n = rows[sl].shape[0]
            # (n, ph, kh, C, W): the bin's rows, then the max over them
            g = feats[batch_index[sl][:, None, None], :, rows[sl], :]
            g = torch.where(rows_ok[sl][:, :, :, None, None], g, neg).amax(dim=2)  # (n, ph, C, W)
            idx = cols[sl].reshape(n, 1, 1, pw * kw).expand(n, ph, channels, pw * kw)
            g = torch.gather(g, 3, idx).reshape(n, ph, channels, pw, kw)
            g = torch.where(cols_ok[sl][:, None, None, :, :], g, neg).amax(dim=4)  # (n, ph, C, pw)
            g = g.permute(0, 2, 1, 3)
            out[sl] = torch.where(empty[sl][:, None, :, :], torch.zeros_like(g), g)
    return out


def box_iou_legacy(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, 4), (M, 4) -> (N, M) IoU with the legacy +1 convention, in the kernels' order of ops."""
    area_a = (a[:, 2] - a[:, 0] + 1) * (a[:, 3] - a[:, 1] + 1)
    area_b = (b[:, 2] - b[:, 0] + 1) * (b[:, 3] - b[:, 1] + 1)
    xx1 = torch.maximum(a[:, None, 0], b[None, :, 0])
    yy1 = torch.maximum(a[:, None, 1], b[None, :, 1])
    xx2 = torch.minimum(a[:, None, 2], b[None, :, 2])
    yy2 = torch.minimum(a[:, None, 3], b[None, :, 3])
    w = torch.clamp(xx2 - xx1 + 1, min=0)
    h = torch.clamp(yy2 - yy1 + 1, min=0)
    inter = w * h
    return inter / (area_a[:, None] + area_b[None, :] - inter)


def nms(boxes: torch.Tensor, scores: torch.Tensor, threshold: float, *, strict: bool | None = None) -> torch.Tensor:
    """Greedy NMS -> int64 indices of the kept boxes, ascending (the public kernels' order).

    ``strict=None`` follows the input's device as the public code does: CPU suppresses at
    ``IoU >= threshold``, CUDA at ``IoU > threshold``; pass True/False to fix it.
    """
    if boxes.dim() != 2 or boxes.shape[1] != 4 or scores.shape != boxes.shape[:1]:
        raise ValueError(f"nms wants (N, 4) boxes and (N,) scores, got {tuple(boxes.shape)}, {tuple(scores.shape)}")
    dev = boxes.device
    n = boxes.shape[0]
    if n == 0:
        return torch.zeros(0, dtype=torch.long, device=dev)
    if strict is None:
        strict = dev.type == "cuda"
    with _no_autocast(dev):
        b = boxes.float()
        order = torch.sort(scores.float(), descending=True, stable=True).indices
        b = b[order]
        thr = torch.tensor(threshold, dtype=torch.float32, device=dev)
        rows = []
        step = max(1, _CHUNK_ELEMENTS // n)
        for s in range(0, n, step):
            iou = box_iou_legacy(b[s : s + step], b)
            rows.append(iou > thr if strict else iou >= thr)
        over = torch.cat(rows).cpu().numpy()
    removed = np.zeros(n, dtype=bool)
    keep = []
    for i in range(n):
        if removed[i]:
            continue
        keep.append(i)
        removed |= over[i]  # only entries after i matter; earlier ones are settled
    kept = order[torch.as_tensor(keep, dtype=torch.long, device=dev)]
    return torch.sort(kept).values
