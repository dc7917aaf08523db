"""Keypoint sampling (HeadConfig.keypoints): the points of a box by hand, and which features a query reads."""
import math
from dataclasses import replace

import torch

from vip3d.config import CPU_TINY
from vip3d.model import detr3d_head
from vip3d.model.boxes import encode_boxes
from vip3d.model.detr3d_head import BOX_KEYPOINTS, DecoderLayer, box_keypoints

torch.set_num_threads(1)


def test_box_keypoints_of_a_turned_box_by_hand():
    # a 2 m wide, 4 m long, 1.5 m high box at (10, 5, 1) facing +y (yaw 90 deg)
    codes = encode_boxes(torch.tensor([[[10.0, 5.0, 1.0, 2.0, 4.0, 1.5, math.pi / 2, 0.0, 0.0]]]))
    units = torch.tensor(BOX_KEYPOINTS)[None, None]
    pts = box_keypoints(codes[..., :3], codes, units)[0, 0]
    expected = torch.tensor([[10.0, 5.0, 1.0],
                             [9.0, 7.0, 0.85], [11.0, 7.0, 0.85],  # front-left (its left is -x), front-right
                             [9.0, 3.0, 0.85], [11.0, 3.0, 0.85],  # rear-left, rear-right
                             [10.0, 5.0, 1.6]])  # the top: 0.4 of the height above the centre
    assert torch.allclose(pts, expected, atol=1e-5)
    # no box yet (the first layer): every point on the reference point
    assert torch.allclose(box_keypoints(codes[..., :3], None, units)[0, 0], codes[0, 0, :3].expand(6, 3))


def test_each_keypoint_reads_its_own_pixels(monkeypatch):
    """A feature map that is 1 only around one lamp corner's projection changes the query's sampled
    features only through that point's channel block."""
    monkeypatch.setattr(detr3d_head, "LEARNED_KEYPOINTS", 0)  # the fixed points only
    cfg = replace(CPU_TINY.model.head, keypoints=True)
    layer = DecoderLayer(cfg, num_levels=1)
    c = cfg.hidden_dim
    # one camera looking along ego +x, 100 x 100 px, f = 50
    K = torch.tensor([[50.0, 0.0, 50.0], [0.0, 50.0, 50.0], [0.0, 0.0, 1.0]])
    cam_from_ego = torch.tensor([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    ego_to_image = (K @ cam_from_ego)[None, None]  # (1, 1, 3, 4)
    codes = encode_boxes(torch.tensor([[[10.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]]]))
    pts = box_keypoints(codes[..., :3], codes, layer.fixed_keypoints[None, None])[0, 0]  # (6, 3)
    uv = torch.stack([50 - 50 * pts[:, 1] / pts[:, 0], 50 - 50 * pts[:, 2] / pts[:, 0]], -1)
    feat = torch.zeros(1, 1, c, 100, 100)
    u, v = uv[1].round().long().tolist()  # front-left lamp corner (x = 12, y = +1)
    feat[..., v - 1:v + 2, u - 1:u + 2] = 1.0
    captured = {}
    layer.out_proj.register_forward_hook(lambda m, i, o: captured.update(x=i[0].detach()))
    query = torch.zeros(1, 1, c)
    layer(query, torch.zeros_like(query), torch.full((1, 1, 3), 0.5), codes[..., :3], [feat], ego_to_image,
          (100, 100), torch.zeros(1, 1, dtype=torch.bool), codes)
    blocks = captured["x"].view(6, c).abs().sum(-1)
    assert blocks[1] > 0 and torch.count_nonzero(blocks) == 1
