"""Box parameterisation shared by the head, the matcher and the criterion.

A box on disk / in batches is (x, y, z, w, l, h, yaw, vx, vy) [m, m, m, m, m, m, rad, m/s, m/s]
in the ego frame. The head regresses the *code* (DETR3D's):

    code = (x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy)        (..., 10)

Log-sizes make the L1 loss relative; sin/cos avoid the 2*pi wrap of yaw.
"""
from __future__ import annotations

import torch

BOX_DIM = 9
CODE_DIM = 10


def encode_boxes(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 9) boxes -> (..., 10) codes; sizes are clamped to 1 cm before the log."""
    xyz, wlh, yaw, vel = boxes[..., 0:3], boxes[..., 3:6], boxes[..., 6:7], boxes[..., 7:9]
    return torch.cat([xyz, wlh.clamp_min(0.01).log(), yaw.sin(), yaw.cos(), vel], dim=-1)


def decode_boxes(codes: torch.Tensor) -> torch.Tensor:
    """(..., 10) codes -> (..., 9) boxes (yaw = atan2(sin, cos))."""
    xyz, logwlh, sin, cos, vel = codes[..., 0:3], codes[..., 3:6], codes[..., 6:7], codes[..., 7:8], codes[..., 8:10]
    return torch.cat([xyz, logwlh.exp(), torch.atan2(sin, cos), vel], dim=-1)


def code_yaw(codes: torch.Tensor) -> torch.Tensor:
    """(..., 10) codes -> (...,) yaw [rad]."""
    return torch.atan2(codes[..., 6], codes[..., 7])


def circle_nms(centres_xy: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor, radius_m: float) -> torch.Tensor:
    """(N,) bool: the boxes kept by class-wise circle NMS (CenterPoint's) on the ground plane.

    In order of falling score (ties: lower index first) a box is kept unless a kept box of its
    class lies within ``radius_m`` of its centre. ``centres_xy`` (N, 2) [m], ``scores`` (N,),
    ``labels`` (N,). ``radius_m`` <= 0 keeps every box.
    """
    n = scores.shape[0]
    if radius_m <= 0 or n == 0:
        return torch.ones(n, dtype=torch.bool, device=scores.device)
    keep = torch.zeros(n, dtype=torch.bool, device=scores.device)
    near = (torch.cdist(centres_xy.double(), centres_xy.double()) < radius_m) & (labels[:, None] == labels[None, :])
    suppressed = torch.zeros_like(keep)
    for i in torch.sort(scores, descending=True, stable=True).indices.tolist():
        if not suppressed[i]:
            keep[i] = True
            suppressed |= near[i]
    return keep
