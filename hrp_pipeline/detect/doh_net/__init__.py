"""The public 100DOH hand-object detector (Shan et al., CVPR 2020) in plain PyTorch.

A re-implementation of github.com/ddshan/hand_object_detector's test-time path (ResNet-101
Faster R-CNN with the hand contact/offset/side heads) without its compiled extension and
without torchvision, loading its checkpoint with an exact key check. One module per idea:
:mod:`.backbone`, :mod:`.proposals`, :mod:`.roi_ops`, :mod:`.heads`, :mod:`.model`,
:mod:`.checkpoint`, :mod:`.runner`. docs/design.md lists the quirks of the public code
it keeps on purpose.
"""

from hrp_pipeline.detect.doh_net.checkpoint import (
    CheckpointError,
    checkpoint_sha256,
    load_checkpoint,
)
from hrp_pipeline.detect.doh_net.model import HandObjectNet, NetOutput
from hrp_pipeline.detect.doh_net.roi_ops import nms, roi_align, roi_pool
from hrp_pipeline.detect.doh_net.runner import (
    DohRunner,
    RunnerConfig,
    image_blob,
    image_scale,
)

__all__ = [
    "CheckpointError",
    "DohRunner",
    "HandObjectNet",
    "NetOutput",
    "RunnerConfig",
    "checkpoint_sha256",
    "image_blob",
    "image_scale",
    "load_checkpoint",
    "nms",
    "roi_align",
    "roi_pool",
]
