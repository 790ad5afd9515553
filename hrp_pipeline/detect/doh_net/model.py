"""``HandObjectNet``: the public 100DOH Faster R-CNN (ResNet-101 C4) at test time.

Same submodules, same parameter and buffer names as ``resnet(pascal_classes, 101)`` of
github.com/ddshan/hand_object_detector, so its checkpoint's ``model`` state dict loads with an
exact key check (:mod:`.checkpoint`). The modules that own state are ``RCNN_base``,
``RCNN_top``, ``RCNN_rpn.{RPN_Conv, RPN_cls_score, RPN_bbox_pred}``, ``RCNN_cls_score``,
``RCNN_bbox_pred`` and ``extension_layer.{hand_contact_state_layer.0, .3, hand_dydx_layer,
hand_lr_layer}``; the public proposal, anchor-target and proposal-target layers, the RoI layers
and the loss modules hold no parameters or buffers (their anchors and normalisers are plain
attributes, the losses' ``weight`` buffers are None), so nothing of theirs is in the checkpoint.

Forward (``_fasterRCNN.forward`` in eval mode): base features -> RPN -> 300 proposals per image
-> RoIAlign/RoIPool 7 x 7 of the RoIs and of the 0.3-padded RoIs -> ``RCNN_top`` and a spatial
mean (``.mean(3).mean(2)``) -> class softmax, box deltas and the extension heads. Images of a
batch are independent (the public code runs one at a time; ``enlarge_bbox`` there only works
for one), so a batch gives each image's batch-1 result to float rounding.

The net is inference-only: :meth:`HandObjectNet.train` keeps every module in eval mode
(BatchNorm on stored statistics, Dropout off), as the public detector is used at test time.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from hrp_pipeline.detect.doh_net.backbone import resnet101_c4
from hrp_pipeline.detect.doh_net.heads import (
    ExtensionLayer,
    box_predictors,
    enlarge_rois,
)
from hrp_pipeline.detect.doh_net.proposals import (
    NUM_ANCHORS,
    POST_NMS_TOP_N,
    PRE_NMS_TOP_N,
    RPN_NMS_THRESHOLD,
    RPNHead,
    propose,
    shifted_anchors,
)
from hrp_pipeline.detect.doh_net.roi_ops import roi_align, roi_pool

POOLING_MODES = ("align", "pool")
POOLING_SIZE = 7
SPATIAL_SCALE = 1.0 / 16.0


@dataclass(frozen=True)
class NetOutput:
    """Raw per-RoI outputs, float32, for B images of R RoIs each (R = post-NMS top N)."""

    rois: torch.Tensor  # (B, R, 5) [batch index, x1, y1, x2, y2] in blob pixels
    cls_prob: torch.Tensor  # (B, R, 3) softmax over (background, targetobject, hand)
    bbox_pred: torch.Tensor  # (B, R, 12) normalised class-specific deltas
    contact: torch.Tensor  # (B, R, 5) contact-state logits (padded RoIs)
    offset: torch.Tensor  # (B, R, 3) [mag, 0.1 * unit dx, 0.1 * unit dy] (padded RoIs)
    side: torch.Tensor  # (B, R, 1) hand-side logit (unpadded RoIs)


class HandObjectNet(nn.Module):
    """The public hand-object detector; ``pooling_mode`` is the checkpoint's ``'align'|'pool'``.

    ``pre_nms_top_n``/``post_nms_top_n``/``rpn_nms_threshold`` default to the public ``TEST``
    values; they are settable so tests can run a random ResNet-101 on few RoIs.
    """

    def __init__(
        self,
        pooling_mode: str = "align",
        *,
        pre_nms_top_n: int = PRE_NMS_TOP_N,
        post_nms_top_n: int = POST_NMS_TOP_N,
        rpn_nms_threshold: float = RPN_NMS_THRESHOLD,
    ) -> None:
        super().__init__()
        if pooling_mode not in POOLING_MODES:
            raise ValueError(f"pooling_mode must be one of {POOLING_MODES}, got {pooling_mode!r}")
        if post_nms_top_n < 1:
            raise ValueError(f"post_nms_top_n must be >= 1, got {post_nms_top_n}")
        self.pooling_mode = pooling_mode
        self.pre_nms_top_n = pre_nms_top_n
        self.post_nms_top_n = post_nms_top_n
        self.rpn_nms_threshold = rpn_nms_threshold
        self.RCNN_base, self.RCNN_top = resnet101_c4()
        self.RCNN_rpn = RPNHead(1024, NUM_ANCHORS)
        self.RCNN_cls_score, self.RCNN_bbox_pred = box_predictors()
        self.extension_layer = ExtensionLayer()
        self.eval()

    def train(self, mode: bool = True) -> HandObjectNet:
        """Inference only: every module stays in eval mode whatever ``mode`` says."""
        del mode
        return super().train(False)

    def pool(self, base_feat: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) features, (N, 5) RoIs -> (N, C, 7, 7) with the checkpoint's pooling."""
        op = roi_align if self.pooling_mode == "align" else roi_pool
        return op(base_feat, rois, (POOLING_SIZE, POOLING_SIZE), SPATIAL_SCALE).to(base_feat.dtype)

    def head_to_tail(self, pooled: torch.Tensor) -> torch.Tensor:
        """``RCNN_top`` then the spatial mean -> (N, 2048)."""
        return self.RCNN_top(pooled).mean(3).mean(2)

    def forward(self, im_data: torch.Tensor, im_info: torch.Tensor) -> NetOutput:
        """``im_data`` (B, 3, H, W) BGR minus pixel means; ``im_info`` (B, 3) ``[H, W, scale]``."""
        return self.forward_features(self.RCNN_base(im_data), im_info)

    def forward_features(self, base_feat: torch.Tensor, im_info: torch.Tensor) -> NetOutput:
        """Everything after ``RCNN_base`` (exposed so tests can plant feature maps)."""
        b, _, fh, fw = base_feat.shape
        im_info = im_info.to(device=base_feat.device, dtype=torch.float32)
        fg, deltas = self.RCNN_rpn(base_feat)
        anchors = shifted_anchors(fh, fw, device=base_feat.device)
        rois = propose(fg, deltas, anchors, im_info, self.pre_nms_top_n, self.post_nms_top_n, self.rpn_nms_threshold)
        rois_padded = enlarge_rois(rois, im_info)
        feat = self.head_to_tail(self.pool(base_feat, rois.view(-1, 5)))
        feat_padded = self.head_to_tail(self.pool(base_feat, rois_padded.view(-1, 5)))
        bbox_pred = self.RCNN_bbox_pred(feat).float()
        cls_prob = F.softmax(self.RCNN_cls_score(feat).float(), dim=1)
        contact, offset, side = self.extension_layer(feat, feat_padded)
        r = rois.shape[1]
        return NetOutput(
            rois=rois,
            cls_prob=cls_prob.view(b, r, -1),
            bbox_pred=bbox_pred.view(b, r, -1),
            contact=contact.view(b, r, -1),
            offset=offset.view(b, r, -1),
            side=side.view(b, r, -1),
        )
