"""Dense auxiliary supervision of the image features: per-camera centre heatmaps and depth.

The paper's ViP3D starts from a pretrained image backbone (DETR3D's, itself from FCOS3D). No
weights can be downloaded here, and trained from scratch the backbone only receives gradient at
the few hundred points the queries sample: on the small dataset the queries then learned little
more than "which grid point is nearest" (AP at 2 m near 0 after 1500 steps). A 1x1 head on the
finest FPN level predicts, per camera, a heatmap of projected agent centres per class and the log
depth at those centres (CenterNet-style, as the 2D auxiliary heads of Focal-PETR / StreamPETR).
It only adds a loss: inference never reads it.

Targets at FPN cell (i, j) of camera n, for each agent m whose centre projects into camera n:

    c_nm      = projected centre in cells (u / stride_u, v / stride_v)
    sigma_nm  = clamp(projected box width [cells] / 6, 0.5, 2)
    heat_k    = max_m [class_m = k] exp(-|(j + 0.5, i + 0.5) - c_nm|^2 / (2 sigma_nm^2)); 1 at c_nm's cell
    loss_heat = CenterNet focal loss (alpha 2, beta 4), normalised by the number of centre cells
    loss_dep  = |pred_depth - log depth_nm| at the centre cells, normalised the same way
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from vip3d.model.detr3d_head import MIN_DEPTH_M, project_points

#: agents nearer than this to a camera plane get no heatmap target there [m].
MIN_TARGET_DEPTH_M = 0.5


class ImageAuxHead(nn.Module):
    """1x1 convolutions: (B, N, C, h, w) -> heatmap logits (B, N, K, h, w) and log depth (B, N, h, w)."""

    def __init__(self, channels: int, num_classes: int):
        super().__init__()
        self.heat = nn.Conv2d(channels, num_classes, 1)
        self.depth = nn.Conv2d(channels, 1, 1)
        nn.init.constant_(self.heat.bias, -math.log((1 - 0.01) / 0.01))  # start as "no centre here"
        nn.init.constant_(self.depth.bias, math.log(20.0))

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, n = features.shape[:2]
        flat = features.flatten(0, 1)
        heat = self.heat(flat)
        return heat.reshape(b, n, *heat.shape[1:]), self.depth(flat).reshape(b, n, *heat.shape[2:])


@torch.no_grad()
def heatmap_targets(gt_boxes: torch.Tensor, gt_labels: torch.Tensor, gt_valid: torch.Tensor,
                    ego_to_image: torch.Tensor, image_hw: tuple[int, int], map_hw: tuple[int, int],
                    num_classes: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Targets of ``ImageAuxHead`` for one frame of B samples.

    Args:
        gt_boxes: (B, M, 9) ego-frame boxes.  gt_labels: (B, M).  gt_valid: (B, M).
        ego_to_image: (B, N, 3, 4).  image_hw: (H, W) [px].  map_hw: (h, w) of the head's map.
    Returns:
        heat: (B, N, K, h, w) Gaussian targets in [0, 1], exactly 1 at centre cells.
        centre: (B, N, h, w) bool, the centre cells.
        log_depth: (B, N, h, w) log depth [log m] at centre cells (0 elsewhere).
    """
    b, m = gt_valid.shape
    n = ego_to_image.shape[1]
    h, w = map_hw
    dev = gt_boxes.device
    uv, depth = project_points(gt_boxes[..., :3], ego_to_image)  # (B, N, M, 2), (B, N, M)
    su, sv = image_hw[1] / w, image_hw[0] / h
    cu, cv = uv[..., 0] / su, uv[..., 1] / sv  # centre in cells
    inside = (depth > max(MIN_TARGET_DEPTH_M, MIN_DEPTH_M)) & (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
    inside &= gt_valid[:, None, :]
    # focal length [px] from the projection P = K [R | t]: its rows are p0 = fx r0 + cx r2 and p2 = r2
    # (orthonormal rows r of R, K[2] = (0, 0, 1)), so fx = |p0 - (p0 . p2) p2|
    p0, p2 = ego_to_image[..., 0, :3], ego_to_image[..., 2, :3]
    fx = (p0 - (p0 * p2).sum(-1, keepdim=True) * p2).norm(dim=-1)  # (B, N)
    extent = gt_boxes[..., 3:5].amax(dim=-1)  # (B, M) larger footprint side [m]
    width_cells = extent[:, None, :] * fx[..., None] / depth.clamp_min(MIN_TARGET_DEPTH_M) / su
    sigma = (width_cells / 6).clamp(0.5, 2.0)  # (B, N, M)
    jj = torch.arange(w, device=dev, dtype=uv.dtype) + 0.5
    ii = torch.arange(h, device=dev, dtype=uv.dtype) + 0.5
    d2 = (jj.view(1, 1, 1, 1, w) - cu[..., None, None]) ** 2 + (ii.view(1, 1, 1, h, 1) - cv[..., None, None]) ** 2
    gauss = torch.exp(-d2 / (2 * sigma[..., None, None] ** 2)) * inside[..., None, None]  # (B, N, M, h, w)
    ci, cj = cv.floor().long().clamp(0, h - 1), cu.floor().long().clamp(0, w - 1)
    at_centre = (ii.long().view(1, 1, 1, h, 1) == ci[..., None, None]) & (jj.long().view(1, 1, 1, 1, w) == cj[..., None, None])
    at_centre &= inside[..., None, None]
    gauss = torch.where(at_centre, torch.ones_like(gauss), gauss)
    onehot = F.one_hot(gt_labels.clamp(0, num_classes - 1), num_classes).to(gauss.dtype)  # (B, M, K)
    heat = (gauss.unsqueeze(3) * onehot[:, None, :, :, None, None]).amax(dim=2) if m else gauss.new_zeros(b, n, num_classes, h, w)
    centre = at_centre.any(dim=2) if m else torch.zeros(b, n, h, w, dtype=torch.bool, device=dev)
    # log depth of the nearest agent centred in each cell
    log_depth = torch.where(at_centre, depth.clamp_min(MIN_TARGET_DEPTH_M).log()[..., None, None], torch.full_like(gauss, float("inf")))
    log_depth = log_depth.amin(dim=2) if m else gauss.new_zeros(b, n, h, w)
    log_depth = torch.where(centre, log_depth, torch.zeros_like(log_depth))
    return heat, centre, log_depth


def heatmap_loss(heat_logits: torch.Tensor, depth_pred: torch.Tensor, heat: torch.Tensor, centre: torch.Tensor,
                 log_depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """CenterNet focal loss of the heatmap and L1 of log depth at centre cells, each per centre cell."""
    p = heat_logits.sigmoid().clamp(1e-4, 1 - 1e-4)
    pos = heat >= 1.0
    pos_loss = -((1 - p) ** 2 * p.log())[pos].sum()
    neg_loss = -((1 - heat) ** 4 * p**2 * (1 - p).log())[~pos].sum()
    num = centre.sum().clamp_min(1)
    depth = (depth_pred - log_depth).abs()[centre].sum()
    return (pos_loss + neg_loss) / num, depth / num


@torch.no_grad()
def heatmap_proposals(heat_logits: torch.Tensor, log_depth: torch.Tensor, ego_to_image: torch.Tensor,
                      image_hw: tuple[int, int], num: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``num`` strongest heatmap peaks of all cameras lifted to 3D ego points with their depth.

    A peak is a cell that is the maximum of its 3x3 neighbourhood (CenterNet's NMS). Its pixel centre
    (u, v) at depth d (along the optical axis) is the ego point X with P [X, 1] = d (u, v, 1):
    X = M^-1 (d (u, v, 1) - p) for P = [M | p].

    Args:
        heat_logits: (B, N, K, h, w).  log_depth: (B, N, h, w).  ego_to_image: (B, N, 3, 4).
    Returns:
        points: (B, num, 3) ego points [m];  scores: (B, num) peak probabilities;
        index: (B, num) flat index n * h * w + i * w + j of each peak's cell.
    """
    b, n, _, h, w = heat_logits.shape
    score = heat_logits.sigmoid().amax(dim=2)  # (B, N, h, w)
    peak = score == F.max_pool2d(score.flatten(0, 1), 3, 1, 1).reshape(b, n, h, w)
    flat = torch.where(peak, score, torch.zeros_like(score)).flatten(1)  # (B, N*h*w)
    scores, index = flat.topk(min(num, flat.shape[1]), dim=1)
    cam, cell = index // (h * w), index % (h * w)
    i, j = cell // w, cell % w
    su, sv = image_hw[1] / w, image_hw[0] / h
    d = log_depth.flatten(1).gather(1, index).exp()
    pix = torch.stack([(j + 0.5) * su * d, (i + 0.5) * sv * d, d], dim=-1)  # (B, num, 3)
    P = ego_to_image.gather(1, cam[..., None, None].expand(-1, -1, 3, 4))  # (B, num, 3, 4)
    points = torch.linalg.solve(P[..., :3].double(), (pix.double() - P[..., 3].double()).unsqueeze(-1)).squeeze(-1)
    return points.to(heat_logits.dtype), scores, index
