"""The per-RoI heads of the public 100DOH detector: classes, boxes, and the hand extension.

``RCNN_cls_score`` (Linear 2048 -> 3 over ``__background__, targetobject, hand``) and the
class-specific ``RCNN_bbox_pred`` (Linear 2048 -> 12) are owned by the top-level model in the
public checkpoint, so this module only builds them; ``extension_layer``
(``lib/model/extension_layers/extension_layers.py``) is a module of its own here too.

Quirks kept from the public code:

- :func:`enlarge_rois` pads each RoI by 0.3 of its width/height (``x2 - x1``, no +1) on every
  side, clamps x1/y1 at 0 and clamps **x2 by ``im_info[:, 0]`` (the blob height) and y2 by
  ``im_info[:, 1]`` (the width)**, i.e. swapped, and at H/W rather than H-1/W-1.
- Contact state and offset read the features of the *padded* RoIs, the hand side those of the
  unpadded RoIs. All heads run on every RoI, objects and the zero padding rows included (the
  public README: only box and score are meaningful for objects).
- Offset = ``[mag, 0.1 * (dx, dy) / max(|(dx, dy)|, 1e-12)]`` (``F.normalize``), contact state =
  argmax of 5 logits (the Dropout is inactive at test time), side = ``sigmoid(logit) > 0.5``.
- Box deltas are de-normalised with ``BBOX_NORMALIZE_STDS (0.1, 0.1, 0.2, 0.2)`` and means 0
  (``TRAIN.BBOX_NORMALIZE_TARGETS_PRECOMPUTED`` is on in ``cfgs/res101.yml``) and applied to the
  RoIs with :func:`~.proposals.bbox_transform_inv`, then clipped to the blob.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from hrp_pipeline.detect.doh_net.proposals import bbox_transform_inv, clip_boxes

CLASSES = ("__background__", "targetobject", "hand")
OBJECT, HAND = 1, 2
N_CLASSES = len(CLASSES)
N_CONTACT_STATES = 5
FEATURE_DIM = 2048
BBOX_NORMALIZE_STDS = (0.1, 0.1, 0.2, 0.2)
BBOX_NORMALIZE_MEANS = (0.0, 0.0, 0.0, 0.0)
ROI_PAD_RATIO = 0.3


def box_predictors() -> tuple[nn.Linear, nn.Linear]:
    """-> ``(RCNN_cls_score, RCNN_bbox_pred)``."""
    return nn.Linear(FEATURE_DIM, N_CLASSES), nn.Linear(FEATURE_DIM, 4 * N_CLASSES)


class ExtensionLayer(nn.Module):
    """``extension_layer``: hand contact state, offset vector and hand side heads."""

    def __init__(self) -> None:
        super().__init__()
        self.hand_contact_state_layer = nn.Sequential(
            nn.Linear(FEATURE_DIM, 32), nn.ReLU(), nn.Dropout(p=0.5), nn.Linear(32, N_CONTACT_STATES)
        )
        self.hand_dydx_layer = nn.Linear(FEATURE_DIM, 3)
        self.hand_lr_layer = nn.Linear(FEATURE_DIM, 1)

    def forward(self, feat: torch.Tensor, feat_padded: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(N, 2048) unpadded and padded RoI features -> contact logits (N, 5), offset
        ``[mag, dx, dy]`` (N, 3) and side logit (N, 1)."""
        contact = self.hand_contact_state_layer(feat_padded)
        raw = self.hand_dydx_layer(feat_padded).float()
        offset = torch.cat([raw[:, :1], 0.1 * F.normalize(raw[:, 1:], p=2, dim=1)], dim=1)
        side = self.hand_lr_layer(feat)
        return contact.float(), offset, side.float()


def enlarge_rois(rois: torch.Tensor, im_info: torch.Tensor, ratio: float = ROI_PAD_RATIO) -> torch.Tensor:
    """(B, R, 5) RoIs padded as the public ``enlarge_bbox`` (per image; the public code only
    works for one image per batch)."""
    w = rois[:, :, 3] - rois[:, :, 1]
    h = rois[:, :, 4] - rois[:, :, 2]
    out = rois.clone()
    out[:, :, 1] = torch.clamp(rois[:, :, 1] - ratio * w, min=0)
    out[:, :, 2] = torch.clamp(rois[:, :, 2] - ratio * h, min=0)
    x2_cap = im_info[:, 0].view(-1, 1).to(rois.dtype)  # the height: swapped, as the public code
    y2_cap = im_info[:, 1].view(-1, 1).to(rois.dtype)  # the width
    out[:, :, 3] = torch.minimum(rois[:, :, 3] + ratio * w, x2_cap)
    out[:, :, 4] = torch.minimum(rois[:, :, 4] + ratio * h, y2_cap)
    return out


def decode_boxes(rois: torch.Tensor, bbox_pred: torch.Tensor, im_info: torch.Tensor) -> torch.Tensor:
    """(B, R, 5) RoIs and (B, R, 12) normalised deltas -> (B, R, 12) boxes in blob pixels,
    clipped to the blob."""
    stds = torch.tensor(BBOX_NORMALIZE_STDS, dtype=torch.float32, device=bbox_pred.device)
    means = torch.tensor(BBOX_NORMALIZE_MEANS, dtype=torch.float32, device=bbox_pred.device)
    b, r, _ = bbox_pred.shape
    deltas = (bbox_pred.float().reshape(-1, 4) * stds + means).reshape(b, r, -1)
    return clip_boxes(bbox_transform_inv(rois[:, :, 1:5].float(), deltas), im_info.float())
