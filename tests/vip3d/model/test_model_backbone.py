"""ResNet + FPN: strides, widths, and the ResNet-50 parameter count."""
import torch

from vip3d.config import PAPER, BackboneConfig, BlockType, NormType
from vip3d.model.backbone import build_backbone
from vip3d.model.fpn import build_fpn


def test_resnet50_has_the_published_parameter_count():
    # torchvision's resnet50 has 25,557,032 parameters, of which 2048 * 1000 + 1000 are the classifier.
    net = build_backbone(PAPER.model.backbone)
    assert sum(p.numel() for p in net.parameters()) == 25_557_032 - 2_049_000
    assert net.out_channels == (512, 1024, 2048) and net.out_strides == (8, 16, 32)


def test_basic_resnet_strides_and_fpn_widths():
    cfg = BackboneConfig(block=BlockType.BASIC, layers=(1, 1, 1, 1), widths=(8, 16, 32, 64), stem_channels=8,
                         norm=NormType.GROUP, out_stages=(0, 1, 2, 3))
    net = build_backbone(cfg)
    feats = net(torch.zeros(2, 3, 64, 96))
    assert [tuple(f.shape) for f in feats] == [(2, 8, 16, 24), (2, 16, 8, 12), (2, 32, 4, 6), (2, 64, 2, 3)]
    fpn = build_fpn(net.out_channels, 24)
    outs = fpn(feats)
    assert [tuple(o.shape) for o in outs] == [(2, 24, 16, 24), (2, 24, 8, 12), (2, 24, 4, 6), (2, 24, 2, 3)]
