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


def test_pixel_offsets_sample_the_projection_moved_by_each_offset():
    """sample_multiview's window is grid_sample at the projected pixel plus each offset; a moved pixel
    past the image's edge reads nothing."""
    torch.manual_seed(0)
    e2i = _camera_along_x()
    feat = torch.randn(1, 1, 4, 25, 25)  # stride 4 on the 100 px image
    point = torch.tensor([[[10.0, 1.0, 0.5]]])  # u = 50 - 5 = 45, v = 50 - 2.5 = 47.5
    offsets = torch.tensor([[0.0, 0.0], [8.0, -4.0], [-46.0, 0.0]])
    got = detr3d_head.sample_multiview([feat], point, e2i, (100, 100), torch.ones(1, 1, 1), offsets)
    assert got.shape == (1, 3, 4)
    for k, (du, dv) in enumerate(offsets[:2].tolist()):
        grid = torch.tensor([[[[(45 + du) / 100 * 2 - 1, (47.5 + dv) / 100 * 2 - 1]]]])
        want = torch.nn.functional.grid_sample(feat[0], grid, align_corners=False)[0, :, 0, 0]
        assert torch.allclose(got[0, k], want, atol=1e-5)
    assert torch.count_nonzero(got[0, 2]) == 0  # u = -1: outside


def test_the_lamp_window_finds_a_lamp_the_keypoint_misses_and_starts_silent():
    """A bright cell two cells from a keypoint's projection: the keypoint itself reads nothing there,
    the window's attention (keys that score the bright channel) pools that cell's features; with its
    zero-initialised projection the window adds nothing to the query until it has trained."""
    c = 8
    window = detr3d_head.LampWindow(c, radius=2)
    assert window.cells.shape == (25, 2)
    e2i = _camera_along_x()
    k = len(detr3d_head.WINDOW_KEYPOINTS)
    points = torch.tensor([10.0, 1.0, 0.5]).expand(1, 1, k, 3)  # every keypoint at pixel (45, 47.5)
    feat = torch.zeros(1, 1, c, 25, 25)
    # the keypoint's cell: x = 45 / 4 - 0.5 = 10.75, y = 11.375 -> a lamp at cells (13, 11) (+8 px in u)
    feat[0, 0, :, 11, 13] = torch.arange(1.0, c + 1)
    with torch.no_grad():
        window.key.weight.zero_()
        window.key.bias.zero_()
        window.key.weight[:, 0] = 10.0  # the key of a cell: 10 x its first channel on every dimension
        window.query.weight.zero_()
        window.query.bias.fill_(1.0)
    query = torch.zeros(1, 1, c)
    assert torch.count_nonzero(window(query, points, feat, e2i, (100, 100))) == 0  # starts silent
    captured = {}
    window.proj.register_forward_hook(lambda m, i, o: captured.update(x=i[0].detach()))
    window(query, points, feat, e2i, (100, 100))
    pooled = captured["x"].view(k, c)
    # the sample at offset (+8, 0) px, (x, y) = (12.75, 11.375), weighs the bright cell most, 0.75 x 0.625
    # (the next, at (12.75, 10.375), 0.75 x 0.375): the softmax of keys 10 x 32 x that / sqrt(32) is all on it
    bright = 0.75 * 0.625 * torch.arange(1.0, c + 1)
    assert torch.allclose(pooled, bright.expand(k, c), rtol=0.02)
    bare = detr3d_head.sample_multiview([feat], points[0], e2i, (100, 100), torch.ones(1, k, 1))
    assert torch.count_nonzero(bare) == 0  # the keypoint alone does not see it


def test_a_lamp_window_needs_keypoints():
    import pytest
    with pytest.raises(ValueError, match="lamp_window must be >= 0 and needs keypoints"):
        replace(CPU_TINY.model.head, lamp_window=2)
    replace(CPU_TINY.model.head, keypoints=True, lamp_window=2)  # with them: fine
