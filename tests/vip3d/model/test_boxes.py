"""Box codes round trip; class-wise circle NMS by hand."""
import math

import torch

from vip3d.model.boxes import circle_nms, decode_boxes, encode_boxes


def test_codes_round_trip():
    boxes = torch.tensor([[1.0, -2.0, 0.8, 1.9, 4.5, 1.6, 3.0, 5.0, -1.0], [0.0, 0.0, 0.0, 0.6, 0.6, 1.8, -math.pi / 2, 0, 0]])
    assert torch.allclose(decode_boxes(encode_boxes(boxes)), boxes, atol=1e-6)


def test_encode_by_hand():
    """A 2 x 4.5 x 1.5 m car at (1, -2, 0.75) facing +y (yaw pi/2), moving 3 m/s along +y: the code
    (x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy) by hand; a swapped or mis-ordered
    encode/decode pair would still round-trip, not this."""
    box = torch.tensor([1.0, -2.0, 0.75, 2.0, 4.5, 1.5, math.pi / 2, 0.0, 3.0], dtype=torch.float64)
    expected = torch.tensor([1.0, -2.0, 0.75, math.log(2.0), math.log(4.5), math.log(1.5), 1.0, 0.0, 0.0, 3.0],
                            dtype=torch.float64)
    assert torch.allclose(encode_boxes(box), expected, atol=1e-12)
    assert torch.allclose(decode_boxes(expected), box, atol=1e-12)
    # a size below 1 cm is clamped before the log: log(0.01)
    assert encode_boxes(torch.tensor([0.0, 0, 0, 0.0, 1.0, 1.0, 0.0, 0, 0]))[3].item() == torch.tensor(0.01).log().item()


def test_circle_nms_by_hand():
    """Five boxes, by falling score 0, 1, 4, 3, 2. At 1.4 m: vehicle 0 suppresses vehicle 1 (0.8 m
    away) but not pedestrian 2 (0.5 m, another class); 4 lies 0.98 m from 1, which was suppressed and
    so suppresses nothing, and 1.5 m from 0: kept; 3 is 2.5 m from 0 and 1.58 m from 4: kept.
    At 2 m, 0 suppresses 4 as well."""
    xy = torch.tensor([[0.0, 0.0], [0.8, 0.0], [0.0, 0.5], [2.5, 0.0], [1.2, 0.9]])
    scores = torch.tensor([0.9, 0.85, 0.3, 0.6, 0.7])
    labels = torch.tensor([0, 0, 1, 0, 0])
    assert circle_nms(xy, scores, labels, 1.4).tolist() == [True, False, True, True, True]
    assert circle_nms(xy, scores, labels, 2.0).tolist() == [True, False, True, True, False]
    assert circle_nms(xy, scores, labels, 2.6).tolist() == [True, False, True, False, False]  # 3 too
    assert circle_nms(xy, scores, labels, 0.0).all()  # off
    # equal scores: the lower index wins
    assert circle_nms(xy[:2], torch.tensor([0.5, 0.5]), labels[:2], 1.0).tolist() == [True, False]
    assert circle_nms(xy[:0], scores[:0], labels[:0], 1.0).shape == (0,)
