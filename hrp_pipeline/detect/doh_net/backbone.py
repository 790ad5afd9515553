"""ResNet-101 of the public 100DOH detector, split as its Faster R-CNN uses it.

``RCNN_base`` is ``Sequential(conv1, bn1, relu, maxpool, layer1, layer2, layer3)`` (stride 16,
1024 channels) and ``RCNN_top`` is ``Sequential(layer4)`` (run on the 7 x 7 pooled RoIs, giving
4 x 4 x 2048), with the module names of ``lib/model/faster_rcnn/resnet.py`` so that the public
checkpoint's keys (``RCNN_base.4.0.conv1.weight``, ``RCNN_top.0.2.bn3.running_var``, ...) load
as they are. Written here because torchvision is not a dependency, and because the public
ResNet differs from torchvision's in two places.

Quirks kept from the public code:

- The stem's max-pool is ``MaxPool2d(3, stride=2, padding=0, ceil_mode=True)`` (torchvision:
  padding 1, floor), so a 600 x 800 blob gives a 38 x 50 feature map.
- A strided Bottleneck puts the stride on its first 1x1 conv (the Caffe layout), not on the
  3x3 conv; layer4 keeps stride 2, so ``RCNN_top`` maps 7 x 7 RoIs to 4 x 4.
- BatchNorm always uses the stored running statistics (the detector fixes every BN layer);
  ``eps`` is PyTorch's default 1e-5.
"""

from __future__ import annotations

import torch
from torch import nn

RESNET101_BLOCKS = (3, 4, 23, 3)
EXPANSION = 4


class Bottleneck(nn.Module):
    """1x1 (stride here) -> 3x3 -> 1x1 x4, with an optional projection shortcut."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, kernel_size=1, stride=stride, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * EXPANSION, kernel_size=1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * EXPANSION)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        residual = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + residual)


def make_layer(inplanes: int, planes: int, blocks: int, stride: int) -> nn.Sequential:
    """One ResNet stage; the first block projects (1x1 conv + BN) when shape changes."""
    downsample = None
    if stride != 1 or inplanes != planes * EXPANSION:
        downsample = nn.Sequential(
            nn.Conv2d(inplanes, planes * EXPANSION, kernel_size=1, stride=stride, bias=False),
            nn.BatchNorm2d(planes * EXPANSION),
        )
    layers = [Bottleneck(inplanes, planes, stride, downsample)]
    layers += [Bottleneck(planes * EXPANSION, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


def resnet101_c4(blocks: tuple[int, int, int, int] = RESNET101_BLOCKS) -> tuple[nn.Sequential, nn.Sequential]:
    """-> ``(RCNN_base, RCNN_top)`` with the public module indices (0 conv1, 1 bn1, 2 relu,
    3 maxpool, 4..6 layer1..3; top 0 = layer4)."""
    base = nn.Sequential(
        nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False),
        nn.BatchNorm2d(64),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(kernel_size=3, stride=2, padding=0, ceil_mode=True),
        make_layer(64, 64, blocks[0], 1),
        make_layer(256, 128, blocks[1], 2),
        make_layer(512, 256, blocks[2], 2),
    )
    top = nn.Sequential(make_layer(1024, 512, blocks[3], 2))
    return base, top
