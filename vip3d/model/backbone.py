"""A ResNet image backbone written here (no weight hub is reachable on these machines).

He et al., "Deep Residual Learning for Image Recognition": a stride-4 stem (7x7 conv stride 2 +
3x3 max-pool) and four stages of residual blocks; stage i (0-based) has stride 4 * 2**i.
ResNet-18/34 use BasicBlock (two 3x3 convs), ResNet-50 uses Bottleneck (1x1, 3x3, 1x1 with a
4x wider output). Depth, widths and the norm layer come from BackboneConfig, so the CPU presets can
use a small ResNet-like net and the paper preset a ResNet-50.
"""
from __future__ import annotations

import torch
from torch import nn

from vip3d.config import BackboneConfig, BlockType, NormType


def make_norm(kind: NormType, channels: int) -> nn.Module:
    """A norm layer over ``channels``; GroupNorm keeps train and eval identical at tiny batches."""
    if kind is NormType.BATCH:
        return nn.BatchNorm2d(channels)
    for groups in (32, 16, 8, 4, 2):  # as many groups as keep >= 4 channels per group
        if channels % groups == 0 and channels // groups >= 4:
            return nn.GroupNorm(groups, channels)
    return nn.GroupNorm(1, channels)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut; expansion 1."""

    expansion = 1

    def __init__(self, in_ch: int, width: int, stride: int, norm: NormType):
        super().__init__()
        out_ch = width * self.expansion
        self.conv1 = nn.Conv2d(in_ch, width, 3, stride, 1, bias=False)
        self.norm1 = make_norm(norm, width)
        self.conv2 = nn.Conv2d(width, out_ch, 3, 1, 1, bias=False)
        self.norm2 = make_norm(norm, out_ch)
        self.shortcut = _shortcut(in_ch, out_ch, stride, norm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
        y = torch.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return torch.relu(y + self.shortcut(x))


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carrying the stride), 1x1 expand by 4, plus shortcut (ResNet-50 style)."""

    expansion = 4

    def __init__(self, in_ch: int, width: int, stride: int, norm: NormType):
        super().__init__()
        out_ch = width * self.expansion
        self.conv1 = nn.Conv2d(in_ch, width, 1, bias=False)
        self.norm1 = make_norm(norm, width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
        self.norm2 = make_norm(norm, width)
        self.conv3 = nn.Conv2d(width, out_ch, 1, bias=False)
        self.norm3 = make_norm(norm, out_ch)
        self.shortcut = _shortcut(in_ch, out_ch, stride, norm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, 4 * width, H / stride, W / stride)."""
        y = torch.relu(self.norm1(self.conv1(x)))
        y = torch.relu(self.norm2(self.conv2(y)))
        y = self.norm3(self.conv3(y))
        return torch.relu(y + self.shortcut(x))


def _shortcut(in_ch: int, out_ch: int, stride: int, norm: NormType) -> nn.Module:
    """Identity when shapes match, else a strided 1x1 projection (ResNet option B)."""
    if stride == 1 and in_ch == out_ch:
        return nn.Identity()
    return nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), make_norm(norm, out_ch))


class ResNet(nn.Module):
    """Stem + 4 stages; ``forward`` returns the feature maps of ``cfg.out_stages``."""

    def __init__(self, cfg: BackboneConfig):
        super().__init__()
        self.cfg = cfg
        block = BasicBlock if cfg.block is BlockType.BASIC else Bottleneck
        self.stem = nn.Sequential(
            nn.Conv2d(3, cfg.stem_channels, 7, 2, 3, bias=False),
            make_norm(cfg.norm, cfg.stem_channels),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        stages = []
        in_ch = cfg.stem_channels
        for i, (depth, width) in enumerate(zip(cfg.layers, cfg.widths)):
            stride = 1 if i == 0 else 2
            blocks = []
            for j in range(depth):
                blocks.append(block(in_ch, width, stride if j == 0 else 1, cfg.norm))
                in_ch = width * block.expansion
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)
        #: channels of each returned map, in out_stages order (the FPN's input widths).
        self.out_channels = tuple(cfg.widths[i] * block.expansion for i in cfg.out_stages)
        #: stride of each returned map [input pixels per feature cell].
        self.out_strides = tuple(4 * 2**i for i in cfg.out_stages)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    @property
    def first_conv(self) -> nn.Conv2d:
        """The image-facing convolution (the differentiability test checks its gradient)."""
        return self.stem[0]

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        """(B, 3, H, W) -> [(B, C_i, H / s_i, W / s_i) for i in out_stages]."""
        x = self.stem(images)
        outs = []
        for i, stage in enumerate(self.stages):
            x = stage(x)
            if i in self.cfg.out_stages:
                outs.append(x)
        return outs


def build_backbone(cfg: BackboneConfig) -> ResNet:
    """The ResNet described by ``cfg``."""
    return ResNet(cfg)
