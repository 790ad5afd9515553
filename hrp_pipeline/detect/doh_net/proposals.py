"""Anchors, the RPN head and the test-time proposal layer of the public 100DOH detector.

Follows ``lib/model/rpn/{generate_anchors,rpn,proposal_layer,bbox_transform}.py`` of
github.com/ddshan/hand_object_detector with the demo's settings: ``ANCHOR_SCALES [8, 16, 32,
64]``, ``ANCHOR_RATIOS [0.5, 1, 2]`` (12 anchors per cell, ratio-major), ``FEAT_STRIDE 16`` and
the ``TEST`` proposal settings (pre-NMS top 6000, post-NMS top 300, NMS 0.7).

Quirks kept from the public code:

- Anchors use the legacy +1 widths (``generate_anchors``: base window ``[0, 0, 15, 15]``,
  ``np.round`` half-to-even on the ratio sizes, e.g. ratio 0.5 gives 23 x 12).
- :func:`bbox_transform_inv` uses ``w = x2 - x1 + 1`` and centre ``x1 + 0.5 w`` but writes
  ``x2 = ctr + 0.5 w`` with no ``- 1``: it is not the exact inverse of the training transform.
- :func:`clip_boxes` clamps x to ``[0, W - 1]`` and y to ``[0, H - 1]`` of the resized blob.
- The RPN softmax pairs channel ``a`` (background) with channel ``a + 12`` (foreground), as the
  public ``reshape(x, 2)`` trick does; only the foreground half is used.
- The proposal layer's min-size filter (``TEST.RPN_MIN_SIZE = 16``) is commented out in the
  public code: no proposal is dropped for being small, zero-area clipped boxes included.
- Proposals are sorted by score over all anchors, cut to 6000, NMS-ed at 0.7 (CPU ``>=`` /
  CUDA ``>``, see :mod:`.roi_ops`), cut to 300. When fewer survive, the remaining rows are
  *zeros* (box ``[0, 0, 0, 0]``) with the image's batch index; the detector scores those rows
  like real RoIs, so a 1 x 1 px box at the origin can come out as a detection.
- Sorting is stable here (ties in input order); the public ``torch.sort`` is not.
- The public pre-NMS cut tests ``6000 < scores.numel()`` over the whole batch, not per image;
  slicing past the end is a no-op, so per image ``[:6000]`` here gives the same proposals.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hrp_pipeline.detect.doh_net.roi_ops import nms

ANCHOR_SCALES = (8, 16, 32, 64)
ANCHOR_RATIOS = (0.5, 1.0, 2.0)
FEAT_STRIDE = 16
NUM_ANCHORS = len(ANCHOR_SCALES) * len(ANCHOR_RATIOS)
PRE_NMS_TOP_N = 6000
POST_NMS_TOP_N = 300
RPN_NMS_THRESHOLD = 0.7


def _mkanchors(ws: np.ndarray, hs: np.ndarray, x_ctr: float, y_ctr: float) -> np.ndarray:
    ws, hs = ws[:, None], hs[:, None]
    return np.hstack((x_ctr - 0.5 * (ws - 1), y_ctr - 0.5 * (hs - 1), x_ctr + 0.5 * (ws - 1), y_ctr + 0.5 * (hs - 1)))


def _whctrs(anchor: np.ndarray) -> tuple[float, float, float, float]:
    w = anchor[2] - anchor[0] + 1
    h = anchor[3] - anchor[1] + 1
    return w, h, anchor[0] + 0.5 * (w - 1), anchor[1] + 0.5 * (h - 1)


def generate_anchors(base_size: int = 16, ratios=ANCHOR_RATIOS, scales=ANCHOR_SCALES) -> np.ndarray:
    """(len(ratios) * len(scales), 4) float64 reference anchors, ratio-major, centred on
    ``(base_size - 1) / 2``, as the public ``generate_anchors``."""
    ratios = np.asarray(ratios, dtype=np.float64)
    scales = np.asarray(scales, dtype=np.float64)
    w, h, xc, yc = _whctrs(np.array([0, 0, base_size - 1, base_size - 1], dtype=np.float64))
    ws = np.round(np.sqrt(w * h / ratios))
    hs = np.round(ws * ratios)
    out = []
    for anchor in _mkanchors(ws, hs, xc, yc):
        aw, ah, axc, ayc = _whctrs(anchor)
        out.append(_mkanchors(aw * scales, ah * scales, axc, ayc))
    return np.vstack(out)


def shifted_anchors(feat_h: int, feat_w: int, device=None, stride: int = FEAT_STRIDE) -> torch.Tensor:
    """(feat_h * feat_w * A, 4) float32 anchors, cell-major (row, column, anchor)."""
    base = torch.from_numpy(generate_anchors()).float().to(device)
    sx = torch.arange(feat_w, device=device, dtype=torch.float32) * stride
    sy = torch.arange(feat_h, device=device, dtype=torch.float32) * stride
    yy, xx = torch.meshgrid(sy, sx, indexing="ij")
    shifts = torch.stack((xx.reshape(-1), yy.reshape(-1), xx.reshape(-1), yy.reshape(-1)), dim=1)
    return (base.view(1, -1, 4) + shifts.view(-1, 1, 4)).reshape(-1, 4)


def bbox_transform_inv(boxes: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """(B, N, 4) boxes and (B, N, 4k) deltas ``(dx, dy, dw, dh)`` -> (B, N, 4k) boxes."""
    widths = boxes[:, :, 2] - boxes[:, :, 0] + 1.0
    heights = boxes[:, :, 3] - boxes[:, :, 1] + 1.0
    ctr_x = boxes[:, :, 0] + 0.5 * widths
    ctr_y = boxes[:, :, 1] + 0.5 * heights
    dx, dy, dw, dh = (deltas[:, :, k::4] for k in range(4))
    pred_ctr_x = dx * widths.unsqueeze(2) + ctr_x.unsqueeze(2)
    pred_ctr_y = dy * heights.unsqueeze(2) + ctr_y.unsqueeze(2)
    pred_w = torch.exp(dw) * widths.unsqueeze(2)
    pred_h = torch.exp(dh) * heights.unsqueeze(2)
    out = torch.stack(
        (pred_ctr_x - 0.5 * pred_w, pred_ctr_y - 0.5 * pred_h, pred_ctr_x + 0.5 * pred_w, pred_ctr_y + 0.5 * pred_h),
        dim=3,
    )
    return out.reshape(deltas.shape)


def clip_boxes(boxes: torch.Tensor, im_info: torch.Tensor) -> torch.Tensor:
    """(B, N, 4k) boxes clipped to ``[0, W - 1] x [0, H - 1]``, ``im_info`` rows ``[H, W, scale]``."""
    b = boxes.shape[0]
    x_max = (im_info[:, 1] - 1).view(b, 1, 1)
    y_max = (im_info[:, 0] - 1).view(b, 1, 1)
    out = boxes.clone()
    zero = torch.zeros((), dtype=boxes.dtype, device=boxes.device)
    for k, hi in ((0, x_max), (1, y_max), (2, x_max), (3, y_max)):
        out[:, :, k::4] = torch.minimum(torch.maximum(out[:, :, k::4], zero), hi)
    return out


class RPNHead(nn.Module):
    """``RCNN_rpn``: 3x3 conv + ReLU, then per-anchor fg/bg logits and box deltas."""

    def __init__(self, in_channels: int = 1024, num_anchors: int = NUM_ANCHORS) -> None:
        super().__init__()
        self.num_anchors = num_anchors
        self.RPN_Conv = nn.Conv2d(in_channels, 512, 3, 1, 1, bias=True)
        self.RPN_cls_score = nn.Conv2d(512, 2 * num_anchors, 1, 1, 0)
        self.RPN_bbox_pred = nn.Conv2d(512, 4 * num_anchors, 1, 1, 0)

    def forward(self, base_feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-> foreground probabilities (B, H*W*A) and deltas (B, H*W*A, 4), cell-major."""
        x = F.relu(self.RPN_Conv(base_feat))
        score = self.RPN_cls_score(x).float()
        b, _, h, w = score.shape
        a = self.num_anchors
        fg = F.softmax(score.view(b, 2, a, h, w), dim=1)[:, 1]  # pairs channel a with a + A
        deltas = self.RPN_bbox_pred(x).float()
        return fg.permute(0, 2, 3, 1).reshape(b, -1), deltas.permute(0, 2, 3, 1).reshape(b, -1, 4)


def propose(
    fg_scores: torch.Tensor,
    deltas: torch.Tensor,
    anchors: torch.Tensor,
    im_info: torch.Tensor,
    pre_nms_top_n: int = PRE_NMS_TOP_N,
    post_nms_top_n: int = POST_NMS_TOP_N,
    nms_threshold: float = RPN_NMS_THRESHOLD,
) -> torch.Tensor:
    """The test-time ``_ProposalLayer`` -> (B, post_nms_top_n, 5) rows ``[i, x1, y1, x2, y2]``,
    zero-padded past the proposals that survive NMS."""
    b = fg_scores.shape[0]
    with torch.autocast(device_type=fg_scores.device.type, enabled=False):
        boxes = bbox_transform_inv(anchors.float().unsqueeze(0).expand(b, -1, -1), deltas.float())
        boxes = clip_boxes(boxes, im_info.float())
        out = torch.zeros(b, post_nms_top_n, 5, device=fg_scores.device, dtype=torch.float32)
        for i in range(b):
            order = torch.sort(fg_scores[i].float(), descending=True, stable=True).indices
            if pre_nms_top_n > 0:
                order = order[:pre_nms_top_n]
            props = boxes[i][order]
            keep = nms(props, fg_scores[i][order].float(), nms_threshold)
            if post_nms_top_n > 0:
                keep = keep[:post_nms_top_n]
            out[i, :, 0] = i
            out[i, : keep.numel(), 1:] = props[keep]
    return out
