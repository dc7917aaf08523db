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


def _camera_along_x(size: int = 100, f: float = 50.0) -> torch.Tensor:
    """(1, 1, 3, 4) ego_to_image of one camera looking along ego +x, ``size`` px square."""
    K = torch.tensor([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])
    cam_from_ego = torch.tensor([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    return (K @ cam_from_ego)[None, None]


def test_the_lamp_window_finds_a_lamp_the_keypoint_misses():
    """A bright cell two cells from a keypoint's projection: the finest level sampled at the keypoint
    reads nothing of it, the window's map there (scores that favour the bright channel) reads the
    bright cell's values, weighed by the bilinear share of the cells whose windows hold it."""
    c = 8
    window = detr3d_head.LampWindow(c, radius=2, dim=c, groups=2)
    feat = torch.zeros(1, 1, c, 25, 25)  # stride 4 on a 100 px image
    # a keypoint at pixel (45, 47.5) is at cell (x, y) = (10.75, 11.375); the lamp at cell (13, 11)
    feat[0, 0, :, 11, 13] = torch.arange(1.0, c + 1)
    with torch.no_grad():
        window.value.weight.copy_(torch.eye(c)[:, :, None, None])
        window.value.bias.zero_()
        window.score.weight.zero_()
        window.score.weight[:, 0] = 100.0  # both groups score a cell by its first channel: 10 (the bound) on the lamp
        window.score.bias.zero_()
    e2i = _camera_along_x()
    point = torch.tensor([[[10.0, 1.0, 0.5]]])
    ones = torch.ones(1, 1, 1)
    pooled = window(feat)
    read = detr3d_head.sample_multiview([pooled], point, e2i, (100, 100), ones)[0, 0]
    # of the four bilinear taps (x 10 / 11, y 11 / 12) the cells at x = 11 (weight 0.75) hold the lamp in
    # their windows (|13 - 11| <= 2); there its softmax weight is e^10 / (e^10 + 24)
    share = 0.75 * torch.exp(torch.tensor(10.0)) / (torch.exp(torch.tensor(10.0)) + 24)
    assert torch.allclose(read, share * torch.arange(1.0, c + 1), rtol=1e-3)
    assert torch.count_nonzero(detr3d_head.sample_multiview([feat], point, e2i, (100, 100), ones)) == 0
    # a window at the map's edge takes the cells inside only: a uniform map stays itself
    flat = torch.full((1, 1, c, 6, 7), 2.0)
    assert torch.allclose(window(flat), flat, atol=1e-5)


def test_a_decoder_layer_with_a_lamp_window_starts_as_one_without():
    torch.manual_seed(0)
    cfg = replace(CPU_TINY.model.head, keypoints=True)
    plain, windowed = DecoderLayer(cfg, num_levels=1), DecoderLayer(replace(cfg, lamp_window=2), num_levels=1)
    windowed.load_state_dict(plain.state_dict(), strict=False)
    c = cfg.hidden_dim
    e2i = _camera_along_x()
    codes = encode_boxes(torch.tensor([[[10.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0, 0.0, 0.0]]]))
    feat = torch.randn(1, 1, c, 25, 25)
    args = (torch.randn(1, 1, c), torch.zeros(1, 1, c), torch.full((1, 1, 3), 0.5), codes[..., :3], [feat], e2i,
            (100, 100), torch.zeros(1, 1, dtype=torch.bool), codes)
    window = detr3d_head.LampWindow(c, 2)(feat)
    assert torch.equal(plain(*args), windowed(*args, window=window))
    with torch.no_grad():
        windowed.lamp_window.weight.normal_()
    assert not torch.allclose(plain(*args), windowed(*args, window=window))  # once trained it reads the window


def test_a_lamp_window_needs_keypoints():
    import pytest
    with pytest.raises(ValueError, match="lamp_window must be >= 0 and needs keypoints"):
        replace(CPU_TINY.model.head, lamp_window=2)
    replace(CPU_TINY.model.head, keypoints=True, lamp_window=2)  # with them: fine
