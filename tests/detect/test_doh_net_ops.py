"""RoI ops, NMS, anchors and box transforms of ``detect.doh_net`` against the public kernels.

The references below are straightforward loops written from ``lib/model/csrc`` of
github.com/ddshan/hand_object_detector (ROIAlign_cpu.cpp, ROIPool_cuda.cu, nms_cpu.cpp/nms.cu),
one sample / one cell / one pair at a time, in float32 like the kernels. The anchor and box
numbers are worked out by hand from ``generate_anchors.py`` and ``bbox_transform.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hrp_pipeline.detect.doh_net.proposals import (
    RPNHead,
    bbox_transform_inv,
    clip_boxes,
    generate_anchors,
    propose,
    shifted_anchors,
)
from hrp_pipeline.detect.doh_net.roi_ops import _c_round, nms, roi_align, roi_pool

f32 = np.float32


def ref_roi_align(feat: np.ndarray, rois: np.ndarray, ph: int, pw: int, scale: float) -> np.ndarray:
    """ROIAlign_cpu.cpp with sampling_ratio 0, one sample at a time."""
    _, c, height, width = feat.shape
    out = np.zeros((len(rois), c, ph, pw), dtype=f32)
    for n, roi in enumerate(rois.astype(f32)):
        b = int(roi[0])
        sw, sh, ew, eh = (f32(v) * f32(scale) for v in roi[1:])
        rw = max(ew - sw, f32(1.0))
        rh = max(eh - sh, f32(1.0))
        bh, bw = f32(rh / f32(ph)), f32(rw / f32(pw))
        gh, gw = math.ceil(rh / f32(ph)), math.ceil(rw / f32(pw))
        for p in range(ph):
            for q in range(pw):
                acc = np.zeros(c, dtype=f32)
                for iy in range(gh):
                    y = f32(sh + f32(p) * bh + f32(iy + 0.5) * bh / f32(gh))
                    for ix in range(gw):
                        x = f32(sw + f32(q) * bw + f32(ix + 0.5) * bw / f32(gw))
                        if y < -1.0 or y > height or x < -1.0 or x > width:
                            continue
                        yy, xx = max(y, f32(0)), max(x, f32(0))
                        y0, x0 = int(yy), int(xx)
                        if y0 >= height - 1:
                            y0 = y1 = height - 1
                            yy = f32(y0)
                        else:
                            y1 = y0 + 1
                        if x0 >= width - 1:
                            x0 = x1 = width - 1
                            xx = f32(x0)
                        else:
                            x1 = x0 + 1
                        ly, lx = yy - y0, xx - x0
                        hy, hx = 1 - ly, 1 - lx
                        fm = feat[b]
                        acc += hy * hx * fm[:, y0, x0] + hy * lx * fm[:, y0, x1] + ly * hx * fm[:, y1, x0] + ly * lx * fm[:, y1, x1]
                out[n, :, p, q] = acc / f32(gh * gw)
    return out


def c_round(v: float) -> int:
    return (math.floor(abs(v) + 0.5)) * (1 if v >= 0 else -1)


def ref_roi_pool(feat: np.ndarray, rois: np.ndarray, ph: int, pw: int, scale: float) -> np.ndarray:
    """ROIPool_cuda.cu, one output cell at a time."""
    _, c, height, width = feat.shape
    out = np.zeros((len(rois), c, ph, pw), dtype=f32)
    for n, roi in enumerate(rois.astype(f32)):
        b = int(roi[0])
        sw, sh, ew, eh = (c_round(float(f32(v) * f32(scale))) for v in roi[1:])
        rw, rh = max(ew - sw + 1, 1), max(eh - sh + 1, 1)
        bh, bw = f32(rh) / f32(ph), f32(rw) / f32(pw)
        for p in range(ph):
            for q in range(pw):
                h0 = min(max((math.floor(f32(p) * bh)) + sh, 0), height)
                h1 = min(max((math.ceil(f32(p + 1) * bh)) + sh, 0), height)
                w0 = min(max((math.floor(f32(q) * bw)) + sw, 0), width)
                w1 = min(max((math.ceil(f32(q + 1) * bw)) + sw, 0), width)
                if h1 <= h0 or w1 <= w0:
                    continue
                out[n, :, p, q] = feat[b, :, h0:h1, w0:w1].reshape(c, -1).max(axis=1)
    return out


def ref_nms(boxes: np.ndarray, scores: np.ndarray, thr: float, strict: bool) -> list[int]:
    """nms_cpu.cpp (``>=``) or nms.cu (``>``); ties in input order."""
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    area = [(b[2] - b[0] + 1) * (b[3] - b[1] + 1) for b in boxes]
    suppressed = [False] * len(boxes)
    for a, i in enumerate(order):
        if suppressed[i]:
            continue
        for j in order[a + 1 :]:
            if suppressed[j]:
                continue
            w = max(f32(0), min(boxes[i][2], boxes[j][2]) - max(boxes[i][0], boxes[j][0]) + 1)
            h = max(f32(0), min(boxes[i][3], boxes[j][3]) - max(boxes[i][1], boxes[j][1]) + 1)
            inter = w * h
            ovr = inter / (area[i] + area[j] - inter)
            if (ovr > thr) if strict else (ovr >= thr):
                suppressed[j] = True
    return [i for i in range(len(boxes)) if not suppressed[i]]


def random_rois(rng: np.random.Generator, n: int, batch: int, width_px: float, height_px: float) -> np.ndarray:
    """Boxes inside, across and outside the image, some zero-size or inverted."""
    x1 = rng.uniform(-0.4 * width_px, 1.2 * width_px, n)
    y1 = rng.uniform(-0.4 * height_px, 1.2 * height_px, n)
    x2 = x1 + rng.uniform(-10, 0.9 * width_px, n)
    y2 = y1 + rng.uniform(-10, 0.9 * height_px, n)
    rois = np.stack([rng.integers(0, batch, n), x1, y1, x2, y2], 1).astype(f32)
    rois[:3, 3:5] = rois[:3, 1:3]  # zero-size
    rois[3] = [0, 0, 0, 0, 0]  # the proposal layer's padding row
    rois[4] = [batch - 1, 0, 0, width_px - 1, height_px - 1]  # the whole image
    rois[5] = [0, width_px - 8, height_px - 8, width_px + 40, height_px + 40]  # over the far border
    return rois


@pytest.mark.parametrize("seed", [0, 1])
def test_roi_align_matches_kernel_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    feat = rng.normal(size=(2, 3, 6, 9)).astype(f32)
    rois = random_rois(rng, 40, 2, 9 * 16, 6 * 16)
    got = roi_align(torch.from_numpy(feat), torch.from_numpy(rois), (7, 7), 1 / 16, 0).numpy()
    np.testing.assert_allclose(got, ref_roi_align(feat, rois, 7, 7, 1 / 16), rtol=1e-5, atol=1e-5)


def test_roi_align_large_rois_use_adaptive_grid() -> None:
    """A 100 x 60-cell RoI samples ceil(100/7) x ceil(60/7) points per bin; a constant map
    stays constant wherever every sample is inside, and the far-out RoI reads zeros."""
    rng = np.random.default_rng(3)
    feat = rng.normal(size=(1, 2, 64, 110)).astype(f32)
    rois = np.array([[0, 40, 30, 1640, 990], [0, 5000, 5000, 5100, 5100]], dtype=f32)
    got = roi_align(torch.from_numpy(feat), torch.from_numpy(rois), (7, 7), 1 / 16, 0).numpy()
    np.testing.assert_allclose(got, ref_roi_align(feat, rois, 7, 7, 1 / 16), rtol=1e-5, atol=1e-5)
    assert np.all(got[1] == 0)
    const = roi_align(torch.ones(1, 1, 64, 110), torch.from_numpy(rois[:1]), (7, 7), 1 / 16, 0)
    np.testing.assert_allclose(const.numpy(), 1.0, rtol=1e-6)


def test_roi_align_empty_and_shape() -> None:
    out = roi_align(torch.zeros(1, 4, 5, 5), torch.zeros(0, 5))
    assert out.shape == (0, 4, 7, 7)
    with pytest.raises(ValueError, match="rois"):
        roi_align(torch.zeros(1, 4, 5, 5), torch.zeros(3, 4))


@pytest.mark.parametrize("seed", [0, 1])
def test_roi_pool_matches_kernel_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    feat = rng.normal(size=(2, 3, 6, 9)).astype(f32)
    rois = random_rois(rng, 40, 2, 9 * 16, 6 * 16)
    got = roi_pool(torch.from_numpy(feat), torch.from_numpy(rois), (7, 7), 1 / 16).numpy()
    np.testing.assert_array_equal(got, ref_roi_pool(feat, rois, 7, 7, 1 / 16))


def test_roi_pool_rounds_halves_away_from_zero() -> None:
    assert _c_round(torch.tensor([2.5, -2.5, 0.5, 1.49, -0.5, 3.0])).tolist() == [3, -3, 1, 1, -1, 3]
    # x1 = 40 px -> 2.5 cells -> C round 3 (torch.round would give 2): column 2 is not pooled
    feat = torch.zeros(1, 1, 4, 8)
    feat[0, 0, :, 2] = 5.0
    got = roi_pool(feat, torch.tensor([[0.0, 40.0, 0.0, 60.0, 48.0]]), (1, 1), 1 / 16)
    assert got.item() == 0.0
    got = roi_pool(feat, torch.tensor([[0.0, 39.0, 0.0, 60.0, 48.0]]), (1, 1), 1 / 16)
    assert got.item() == 5.0


def test_roi_pool_empty_bins_are_zero() -> None:
    feat = torch.full((1, 1, 4, 4), -3.0)
    got = roi_pool(feat, torch.tensor([[0.0, 200.0, 200.0, 300.0, 300.0]]), (2, 2), 1 / 16)
    assert torch.equal(got, torch.zeros(1, 1, 2, 2))
    assert roi_pool(feat, torch.zeros(0, 5)).shape == (0, 1, 7, 7)


@pytest.mark.parametrize("strict", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nms_matches_kernel_loop(seed: int, strict: bool) -> None:
    rng = np.random.default_rng(seed)
    n = 150
    xy = rng.uniform(0, 100, (n, 2))
    wh = rng.uniform(0, 40, (n, 2))
    boxes = np.concatenate([xy, xy + wh], 1).astype(f32)
    scores = rng.choice(np.linspace(0, 1, 30), n).astype(f32)  # many ties
    got = nms(torch.from_numpy(boxes), torch.from_numpy(scores), 0.3, strict=strict).tolist()
    assert got == ref_nms(boxes, scores, 0.3, strict)
    assert got == sorted(got)


def test_nms_edge_cases() -> None:
    assert nms(torch.zeros(0, 4), torch.zeros(0), 0.5).numel() == 0
    # IoU exactly 0.5 with the +1 areas: 10x10 vs 10x5 -> 50 / 100
    boxes = torch.tensor([[0.0, 0.0, 9.0, 9.0], [0.0, 0.0, 9.0, 4.0]])
    scores = torch.tensor([0.9, 0.8])
    assert nms(boxes, scores, 0.5).tolist() == [0]  # CPU kernel: >=
    assert nms(boxes, scores, 0.5, strict=True).tolist() == [0, 1]  # CUDA kernel: >
    # tied identical boxes: the first in input order survives; kept indices ascending
    boxes = torch.tensor([[0.0, 0, 5, 5], [50.0, 50, 60, 60], [0.0, 0, 5, 5], [50.0, 50, 60, 60]])
    assert nms(boxes, torch.tensor([0.5, 0.9, 0.5, 0.9]), 0.3).tolist() == [0, 1]
    # zero-area boxes (x2 == x1) are 1 px wide under the +1 convention and suppress each other
    boxes = torch.tensor([[3.0, 3, 3, 3], [3.0, 3, 3, 3]])
    assert nms(boxes, torch.tensor([0.1, 0.2]), 0.9).tolist() == [1]


def test_anchors_worked_out_by_hand() -> None:
    a = generate_anchors()
    assert a.shape == (12, 4)
    # ratio-major: index = ratio * 4 + scale; ratio 0.5 -> 23 x 12 (np.round(11.5) == 12)
    np.testing.assert_array_equal(a[0], [-84, -40, 99, 55])  # 0.5, 8: 184 x 96 around 7.5
    np.testing.assert_array_equal(a[1], [-176, -88, 191, 103])  # 0.5, 16: 368 x 192
    np.testing.assert_array_equal(a[4], [-56, -56, 71, 71])  # 1, 8: 128 x 128
    np.testing.assert_array_equal(a[7], [-504, -504, 519, 519])  # 1, 64: 1024
    np.testing.assert_array_equal(a[8], [-36, -80, 51, 95])  # 2, 8: 11 x 22 -> 88 x 176
    sa = shifted_anchors(2, 3).numpy()
    assert sa.shape == (2 * 3 * 12, 4)
    np.testing.assert_array_equal(sa[(1 * 3 + 2) * 12 + 4], [-56 + 32, -56 + 16, 71 + 32, 71 + 16])


def test_bbox_transform_inv_and_clip_exact() -> None:
    boxes = torch.tensor([[[0.0, 0.0, 9.0, 19.0]]])  # w 10, h 20, centre (5, 10)
    deltas = torch.tensor([[[0.1, -0.5, math.log(2.0), 0.0, 0.0, 0.0, 0.0, 0.0]]])
    got = bbox_transform_inv(boxes, deltas)
    # class 0: centre (6, 0), size 20 x 20; class 1 (zero deltas): x2 = 10, y2 = 20 (no -1)
    torch.testing.assert_close(got, torch.tensor([[[-4.0, -10.0, 16.0, 10.0, 0.0, 0.0, 10.0, 20.0]]]))
    clipped = clip_boxes(got, torch.tensor([[15.0, 12.0, 1.0]]))  # H 15, W 12
    torch.testing.assert_close(clipped, torch.tensor([[[0.0, 0.0, 11.0, 10.0, 0.0, 0.0, 10.0, 14.0]]]))


def test_rpn_softmax_pairs_channel_a_with_a_plus_12() -> None:
    head = RPNHead(4)
    for m in (head.RPN_Conv, head.RPN_cls_score, head.RPN_bbox_pred):
        torch.nn.init.zeros_(m.weight)
        torch.nn.init.zeros_(m.bias)
    with torch.no_grad():
        head.RPN_cls_score.bias[12:] = torch.arange(12.0)  # fg logits; bg logits 0
        head.RPN_bbox_pred.bias[4 * 5 + 2] = 0.25  # anchor 5, dw
    fg, deltas = head(torch.zeros(1, 4, 2, 3))
    assert fg.shape == (1, 2 * 3 * 12) and deltas.shape == (1, 72, 4)
    torch.testing.assert_close(fg[0].view(6, 12), torch.sigmoid(torch.arange(12.0)).expand(6, 12))
    assert torch.all(deltas[0].view(6, 12, 4)[:, 5, 2] == 0.25)
    assert deltas.abs().sum() == 6 * 0.25


def test_proposals_pad_with_zero_rows_and_keep_tiny_boxes() -> None:
    anchors = torch.tensor([[0.0, 0, 9, 9], [2.0, 2, 11, 11], [30.0, 30, 30.5, 30.2], [200.0, 0, 300, 50]])
    scores = torch.tensor([[0.9, 0.8, 0.7, 0.6], [0.1, 0.2, 0.3, 0.4]])
    deltas = torch.zeros(2, 4, 4)
    info = torch.tensor([[40.0, 100.0, 1.0], [40.0, 100.0, 1.0]])
    rois = propose(scores, deltas, anchors, info, pre_nms_top_n=6000, post_nms_top_n=5, nms_threshold=0.7)
    assert rois.shape == (2, 5, 5)
    # zero deltas still grow x2, y2 by 1 (no -1 in bbox_transform_inv): [0, 0, 10, 10] and
    # [2, 2, 12, 12] overlap by 81 / 161 -> both kept; the sub-pixel box is kept (no min-size
    # filter); anchor 3 becomes [200, 0, 301, 51] and clips to the zero-width [99, 0, 99, 39]
    expected0 = [[0, 0, 0, 10, 10], [0, 2, 2, 12, 12], [0, 30, 30, 31.5, 31.2], [0, 99, 0, 99, 39], [0, 0, 0, 0, 0]]
    torch.testing.assert_close(rois[0], torch.tensor(expected0))
    # image 1: score order 3, 2, 1, 0; batch index 1 also on the zero row
    expected1 = [[1, 99, 0, 99, 39], [1, 30, 30, 31.5, 31.2], [1, 2, 2, 12, 12], [1, 0, 0, 10, 10], [1, 0, 0, 0, 0]]
    torch.testing.assert_close(rois[1], torch.tensor(expected1))
    # with [1, 1, 10, 10] instead the overlap is 100 / 142 = 0.704 >= 0.7: suppressed
    anchors[1] = torch.tensor([1.0, 1, 10, 10])
    rois = propose(scores[:1], deltas[:1], anchors, info[:1], 6000, 5, 0.7)
    torch.testing.assert_close(rois[0, :, 1:], torch.tensor(expected0)[[0, 2, 3, 4, 4], 1:])
