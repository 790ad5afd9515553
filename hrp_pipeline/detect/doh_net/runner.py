"""Frames in, 100DOH ``(hand_dets, obj_dets)`` out: the public ``demo.py`` test path, batched.

:class:`DohRunner` (``detect``, configured by :class:`RunnerConfig`) runs the demo's preprocessing
(:func:`image_blob`), one forward pass per batch and the demo's post-processing (:func:`frame_detections`).
Design notes (pre- and post-processing, the quirks kept from the public code, batching, autocast):
docs/design.md, section hrp_pipeline/detect/doh_net/runner.py.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from hrp_pipeline.detect.doh_net.heads import HAND, OBJECT, decode_boxes
from hrp_pipeline.detect.doh_net.model import HandObjectNet, NetOutput
from hrp_pipeline.detect.doh_net.roi_ops import nms

PIXEL_MEANS = np.array([[[102.9801, 115.9465, 122.7717]]])
TEST_SCALE = 600
TEST_MAX_SIZE = 1000
TEST_NMS = 0.3
N_COLUMNS = 10
AUTOCAST_MODES = ("none", "bf16", "fp16")


@dataclass(frozen=True)
class RunnerConfig:
    device: str = "auto"  # auto -> cuda if available else cpu
    batch_size: int = 4  # frames per forward pass (frames of one clip share a size)
    autocast: str = "none"  # none | bf16 | fp16 (fp16 GPU only; bf16 also on CPU)
    scale: int = TEST_SCALE
    max_size: int = TEST_MAX_SIZE
    score_threshold: float = 0.5  # rows kept per class (hand and object): score > threshold

    def __post_init__(self) -> None:
        if self.autocast not in AUTOCAST_MODES:
            raise ValueError(f"autocast must be one of {AUTOCAST_MODES}, got {self.autocast!r}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.scale < 1 or self.max_size < 1:
            raise ValueError(f"scale and max_size must be >= 1, got {self.scale}, {self.max_size}")
        if not 0.0 <= self.score_threshold < 1.0:
            raise ValueError(f"score_threshold must be in [0, 1), got {self.score_threshold}")
        if self.device != "auto":
            torch.device(self.device)  # raises on a malformed device string


def image_scale(height: int, width: int, scale: int = TEST_SCALE, max_size: int = TEST_MAX_SIZE) -> float:
    """The demo's resize factor for an image of this size."""
    size_min, size_max = min(height, width), max(height, width)
    factor = float(scale) / float(size_min)
    if np.round(factor * size_max) > max_size:
        factor = float(max_size) / float(size_max)
    return factor


def image_blob(frame_rgb: np.ndarray, scale: int = TEST_SCALE, max_size: int = TEST_MAX_SIZE) -> tuple[np.ndarray, float]:
    """(H, W, 3) uint8 RGB -> ((H', W', 3) float32 BGR minus means, factor), as ``_get_image_blob``."""
    im = frame_rgb[:, :, ::-1].astype(np.float32, copy=True)
    im -= PIXEL_MEANS
    factor = image_scale(im.shape[0], im.shape[1], scale, max_size)
    im = cv2.resize(im, None, None, fx=factor, fy=factor, interpolation=cv2.INTER_LINEAR)
    return im, factor


def frame_detections(
    out: NetOutput, i: int, im_info: torch.Tensor, factor: float, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """The demo's per-image post-processing of image ``i`` of a forward pass."""
    scores = out.cls_prob[i]
    boxes = decode_boxes(out.rois[i : i + 1], out.bbox_pred[i : i + 1], im_info[i : i + 1])[0] / factor
    contact = torch.argmax(out.contact[i], dim=1, keepdim=True).float()
    lr = (torch.sigmoid(out.side[i]) > 0.5).float()
    extras = torch.cat([contact, out.offset[i], lr], dim=1)
    result = {}
    for j in (OBJECT, HAND):
        inds = torch.nonzero(scores[:, j] > threshold).flatten()
        if inds.numel() == 0:
            result[j] = np.zeros((0, N_COLUMNS), dtype=np.float32)
            continue
        cls_scores = scores[inds, j]
        order = torch.sort(cls_scores, descending=True, stable=True).indices
        cls_boxes = boxes[inds, 4 * j : 4 * j + 4]
        dets = torch.cat([cls_boxes, cls_scores[:, None], extras[inds]], dim=1)[order]
        keep = nms(cls_boxes[order], cls_scores[order], TEST_NMS)
        result[j] = dets[keep].cpu().numpy().astype(np.float32)
    return result[HAND], result[OBJECT]


class DohRunner:
    """Runs a :class:`HandObjectNet` on frames the way the public demo does, in batches."""

    def __init__(self, net: HandObjectNet, config: RunnerConfig) -> None:
        if config.device == "auto":
            device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        else:
            device = torch.device(config.device)
        if device.type == "cpu" and config.autocast == "fp16":
            raise ValueError("autocast 'fp16' needs a CUDA device; on CPU use 'none' or 'bf16'")
        self.config = config
        self.device = device
        self.net = net.to(device).eval()
        if device.type == "cpu":
            torch.set_flush_denormal(True)

    def _autocast(self):
        if self.config.autocast == "none":
            return contextlib.nullcontext()
        dtype = torch.bfloat16 if self.config.autocast == "bf16" else torch.float16
        return torch.autocast(device_type=self.device.type, dtype=dtype)

    def detect(self, frames: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """frames (N, H, W, 3) uint8 RGB -> per frame (hand_dets, obj_dets), float32 arrays
        of shape (K, 10) with columns [x1, y1, x2, y2, score, contact_state, offset_mag,
        offset_dx, offset_dy, lr] in pixels of the given frames (boxes divided by the
        scale, as the demo), empty (0, 10) arrays when nothing passes."""
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[3] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"frames must be (N, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}")
        results: list[tuple[np.ndarray, np.ndarray]] = []
        cfg = self.config
        for s in range(0, frames.shape[0], cfg.batch_size):
            blobs, factors = zip(*(image_blob(f, cfg.scale, cfg.max_size) for f in frames[s : s + cfg.batch_size]))
            blob = torch.from_numpy(np.stack(blobs)).permute(0, 3, 1, 2).contiguous().to(self.device)
            h, w = blob.shape[2], blob.shape[3]
            im_info = torch.tensor([[h, w, f] for f in factors], dtype=torch.float32, device=self.device)
            with torch.inference_mode(), self._autocast():
                out = self.net(blob, im_info)
            with torch.inference_mode():
                results += [frame_detections(out, i, im_info, factors[i], cfg.score_threshold) for i in range(len(factors))]
        return results
