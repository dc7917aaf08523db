"""Feature pyramid network (Lin et al., 2017) on the backbone's stages.

    lateral_i = conv1x1(C_i)                       (to ``out_channels``)
    top-down: P_top = lateral_top;  P_i = lateral_i + upsample(P_{i+1}) (nearest, to P_i's size)
    output_i = GroupNorm(conv3x3(P_i))

The output norm keeps the features' scale fixed while the (randomly initialised, AdamW-trained)
convolutions grow: without it the FPN output's scale grew ~60x in 1500 steps, the sampled image
term swamped the query and position terms in the decoder's LayerNorm, and every query collapsed
to the same image-independent offset (observed on the small dataset: AP 0).

The DETR3D head samples every returned level at the projected reference points, so all levels
share the head's hidden width.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vip3d.config import NormType
from vip3d.model.backbone import make_norm


class FPN(nn.Module):
    """Top-down pyramid over the given input widths, all outputs ``out_channels`` wide."""

    def __init__(self, in_channels: tuple[int, ...], out_channels: int):
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in in_channels)
        self.output = nn.ModuleList(
            nn.Sequential(nn.Conv2d(out_channels, out_channels, 3, padding=1), make_norm(NormType.GROUP, out_channels))
            for _ in in_channels)

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        """[(B, C_i, H_i, W_i)] finest first -> [(B, out_channels, H_i, W_i)] finest first."""
        laterals = [conv(f) for conv, f in zip(self.lateral, features)]
        for i in range(len(laterals) - 2, -1, -1):
            laterals[i] = laterals[i] + F.interpolate(laterals[i + 1], size=laterals[i].shape[-2:], mode="nearest")
        return [conv(p) for conv, p in zip(self.output, laterals)]


def build_fpn(in_channels: tuple[int, ...], out_channels: int) -> FPN:
    """An FPN from the backbone's output widths to the head's hidden width."""
    return FPN(in_channels, out_channels)
