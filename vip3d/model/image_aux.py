"""Dense auxiliary supervision of the image features: per-camera centre heatmaps and depth.

The paper's ViP3D starts from a pretrained image backbone (DETR3D's, itself from FCOS3D). No
weights can be downloaded here, and trained from scratch the backbone only receives gradient at
the few hundred points the queries sample: on the small dataset the queries then learned little
more than "which grid point is nearest" (AP at 2 m near 0 after 1500 steps). A small head on the
finest FPN level (a 3x3 convolution and ReLU, then 1x1 outputs, as CenterNet's) predicts, per
camera, a heatmap of projected agent centres per class, the log depth at those centres and the
centre's position inside its cell (CenterNet-style, as the 2D auxiliary heads of Focal-PETR /
StreamPETR). Its peaks also seed the heatmap-proposal queries (``heatmap_proposals``).

A convolution cannot tell where in the image (and so along which ray) a cell lies, yet on a flat
road the ray is most of the depth: a ground point seen at an angle a below the horizontal from a
camera h metres up is h / tan(a) away. The head therefore also reads each cell's viewing ray, the
unit ego-frame direction through its pixel centre (``camera_rays``; PETR encodes the same rays as
its 3D position embedding).

Measured on the small dataset's val split (1500 detection-only steps of cpu-small, vehicle /
pedestrian AP at 2 m): a 1x1 head on the stride-8 level 0.057 / 0.171; with the 3x3 trunk and
offsets 0.073 / 0.134; with the rays as well 0.110 / 0.188; on the stride-4 level with depth targets
around the centres too 0.163 / 0.198.

Targets at FPN cell (i, j) of camera n, for each agent m whose centre projects into camera n:

    c_nm      = projected centre in cells (u / stride_u, v / stride_v)
    sigma_nm  = clamp(projected box width [cells] / 6, 0.5, 2)
    heat_k    = max_m [class_m = k] exp(-|(j + 0.5, i + 0.5) - c_nm|^2 / (2 sigma_nm^2)); 1 at c_nm's cell
    loss_heat = CenterNet focal loss (alpha 2, beta 4), normalised by the number of centre cells
    loss_dep  = |pred_depth - log depth_nm| at the cells where heat_nm >= 1/2, of the nearest such
                agent; normalised by the number of those cells
    loss_off  = |pred_offset - (c_nm - floor(c_nm))|_1 at the centre cells, normalised by their number

With ``HeadConfig.lamp_target`` a linear map of the finest level itself (the features the queries
sample, not the head's trunk) also predicts, per cell, the cue attributes (vip3d/data/cues.py) of the
agent whose lamp or head lies there: the cells within ``LAMP_TARGET_RADIUS_M`` (at least
``LAMP_TARGET_MIN_CELLS``; Chebyshev) of the projections of a vehicle's four lamp corners and of a
pedestrian's top (detr3d_head.BOX_KEYPOINTS), the agent's with the nearest centre where several reach
a cell (``lamp_cue_targets``). Why: a lit indicator covers 2-3 px at 15-25 m; at the true lamps a linear probe on the finest level read it with balanced
accuracy 0.71-0.74, at a detected box's lamps (a median 3.5-5 px off) 0.42-0.44, and from the
detection queries, whose cue head was supervised, 0.46-0.51 (results/perception/lamp/). Box and cue
losses on the queries alone train the features at the lamps only where a query happens to sample;
this target trains them at every lamp, and around it, so that a point a cell off still reads the state.

    loss_lamp = per attribute, the class-weighted cross-entropy over its target cells (the weighted
                mean: sum of w_y ce over sum of w_y), summed over the attributes
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from vip3d.data.cues import NUM_CUE_LOGITS, cue_logit_slices
from vip3d.distributed import active, batch_div
from vip3d.model.boxes import encode_boxes
from vip3d.model.detr3d_head import BOX_KEYPOINTS, MIN_DEPTH_M, box_keypoints, project_points

#: agents nearer than this to a camera plane get no heatmap target there [m].
MIN_TARGET_DEPTH_M = 0.5
#: the lamp target covers the cells within this Chebyshev distance of a projected lamp / top [cells
#: of the finest level, 4 px on cpu-small], at least: a 3x3 patch holds the median detected lamp
#: point's miss (3.5 px) and its lower half (results/perception/lamp/cues6000-small-val-errors.json)
LAMP_TARGET_MIN_CELLS = 1
#: ... and the cells within this many metres of it at its depth (a lamp is a patch, not a point: near
#: ones span several cells, and BOX_KEYPOINTS' corners sit a few cm off SimScenes' lamps), up to
#: LAMP_TARGET_MAX_CELLS (a lamp nearer than ~3 m)
LAMP_TARGET_RADIUS_M, LAMP_TARGET_MAX_CELLS = 0.35, 4
#: BOX_KEYPOINTS' indices of the points a class's cues show at: a vehicle's four lamp corners, a
#: pedestrian's top (vip3d classes 0 and 1)
LAMP_KEYPOINTS: tuple[tuple[int, ...], ...] = ((1, 2, 3, 4), (5,))


@dataclass
class ImageAuxOutput:
    """What ``ImageAuxHead`` predicts for B samples of N cameras on an (h, w) feature map.

    Attributes:
        heat: (B, N, K, h, w) centre-heatmap logits per class.
        depth: (B, N, h, w) log depth [log m] of a centre in the cell.
        offset: (B, N, 2, h, w) (u, v) position of that centre inside its cell, in [0, 1] cells.
        lamp: (B, N, NUM_CUE_LOGITS, h, w) cue-attribute logits of a lamp or head in the cell
            (``HeadConfig.lamp_target``), else None.
    """

    heat: torch.Tensor
    depth: torch.Tensor
    offset: torch.Tensor
    lamp: torch.Tensor | None = None


class ImageAuxHead(nn.Module):
    """(B, N, C, h, w) -> ``ImageAuxOutput``: a shared 3x3 conv + ReLU, then 1x1 heads.

    The trunk runs in whatever autocast the caller holds (model/precision.py); the 1x1 heads always
    run in float32, so log depth and offsets are never rounded to bfloat16.
    """

    def __init__(self, channels: int, num_classes: int, hidden: int = 64, lamp_target: bool = False):
        super().__init__()
        # a linear read of the features themselves: what it learns must be in what the queries sample
        self.lamp_cue = nn.Conv2d(channels, NUM_CUE_LOGITS, 1) if lamp_target else None
        self.trunk = nn.Sequential(nn.Conv2d(channels + 3, hidden, 3, padding=1), nn.ReLU())
        self.heat = nn.Conv2d(hidden, num_classes, 1)
        self.depth = nn.Conv2d(hidden, 1, 1)
        self.offset = nn.Conv2d(hidden, 2, 1)
        nn.init.constant_(self.heat.bias, -math.log((1 - 0.01) / 0.01))  # start as "no centre here"
        nn.init.constant_(self.depth.bias, math.log(20.0))

    def forward(self, features: torch.Tensor, rays: torch.Tensor) -> ImageAuxOutput:
        """features (B, N, C, h, w) and their cells' ``camera_rays`` (B, N, 3, h, w)."""
        b, n = features.shape[:2]
        x = self.trunk(torch.cat([features, rays.to(features.dtype)], dim=2).flatten(0, 1))
        with torch.autocast(x.device.type, enabled=False):  # the outputs in float32 (model/precision.py)
            x = x.float()
            heat, depth, offset = self.heat(x), self.depth(x)[:, 0], self.offset(x).sigmoid()
            lamp = None
            if self.lamp_cue is not None:
                lamp = self.lamp_cue(features.flatten(0, 1).float())
                lamp = lamp.reshape(b, n, *lamp.shape[1:])
        return ImageAuxOutput(heat.reshape(b, n, *heat.shape[1:]), depth.reshape(b, n, *depth.shape[1:]),
                              offset.reshape(b, n, *offset.shape[1:]), lamp)


@torch.no_grad()
def camera_rays(ego_to_image: torch.Tensor, image_hw: tuple[int, int], map_hw: tuple[int, int]) -> torch.Tensor:
    """Unit ego-frame directions (B, N, 3, h, w) of the rays through the pixel centres of an (h, w) map.

    The points X with P [X, 1] ~ (u, v, 1) for P = [M | p] are the camera centre -M^-1 p plus
    multiples of M^-1 (u, v, 1): that is the ray's direction.
    """
    h, w = map_hw
    su, sv = image_hw[1] / w, image_hw[0] / h
    u = (torch.arange(w, device=ego_to_image.device, dtype=torch.float64) + 0.5) * su
    v = (torch.arange(h, device=ego_to_image.device, dtype=torch.float64) + 0.5) * sv
    pix = torch.stack([u.view(1, w).expand(h, w), v.view(h, 1).expand(h, w), torch.ones(h, w, dtype=u.dtype,
                                                                                          device=u.device)])
    dirs = torch.einsum("bnij,jhw->bnihw", torch.linalg.inv(ego_to_image[..., :3].double()), pix)
    return F.normalize(dirs, dim=2).to(ego_to_image.dtype)


def focal_x(ego_to_image: torch.Tensor) -> torch.Tensor:
    """(B, N) horizontal focal lengths [px] of (B, N, 3, 4) projections P = K [R | t]: P's rows are
    p0 = fx r0 + cx r2 and p2 = r2 (orthonormal rows r of R, K[2] = (0, 0, 1)), so fx = |p0 - (p0 . p2) p2|."""
    p0, p2 = ego_to_image[..., 0, :3], ego_to_image[..., 2, :3]
    return (p0 - (p0 * p2).sum(-1, keepdim=True) * p2).norm(dim=-1)


@dataclass
class HeatmapTargets:
    """Targets of ``ImageAuxHead`` on an (h, w) map of N cameras for B samples.

    Attributes:
        heat: (B, N, K, h, w) Gaussian targets in [0, 1], exactly 1 at centre cells.
        centre: (B, N, h, w) bool, the cells that hold a projected agent centre.
        depth_cells: (B, N, h, w) bool, the cells with a depth target: those where some agent's
            Gaussian is >= ``DEPTH_TARGET_MIN_HEAT`` (the centre cells and their near neighbours).
        log_depth: (B, N, h, w) log depth [log m] of the nearest such agent's centre (0 elsewhere).
        offset: (B, N, 2, h, w) (u, v) of the centre inside its cell [cells] at centre cells (0 elsewhere).
    """

    heat: torch.Tensor
    centre: torch.Tensor
    depth_cells: torch.Tensor
    log_depth: torch.Tensor
    offset: torch.Tensor


#: cells where an agent's Gaussian reaches this get its centre depth as a target (not only its
#: centre cell: with 2-4 agents per frame, centre cells alone gave the depth head ~4 targets a frame).
DEPTH_TARGET_MIN_HEAT = 0.5


@torch.no_grad()
def heatmap_targets(gt_boxes: torch.Tensor, gt_labels: torch.Tensor, gt_valid: torch.Tensor,
                    ego_to_image: torch.Tensor, image_hw: tuple[int, int], map_hw: tuple[int, int],
                    num_classes: int) -> HeatmapTargets:
    """Targets of ``ImageAuxHead`` for one frame of B samples.

    Args:
        gt_boxes: (B, M, 9) ego-frame boxes.  gt_labels: (B, M).  gt_valid: (B, M).
        ego_to_image: (B, N, 3, 4).  image_hw: (H, W) [px].  map_hw: (h, w) of the head's map.
    """
    (b, m), n, (h, w) = gt_valid.shape, ego_to_image.shape[1], map_hw
    dev = gt_boxes.device
    if m == 0:
        z = gt_boxes.new_zeros(b, n, h, w)
        return HeatmapTargets(gt_boxes.new_zeros(b, n, num_classes, h, w), z.bool(), z.bool(), z,
                              gt_boxes.new_zeros(b, n, 2, h, w))
    uv, depth = project_points(gt_boxes[..., :3], ego_to_image)  # (B, N, M, 2), (B, N, M)
    su, sv = image_hw[1] / w, image_hw[0] / h
    cu, cv = uv[..., 0] / su, uv[..., 1] / sv  # centre in cells
    inside = (depth > max(MIN_TARGET_DEPTH_M, MIN_DEPTH_M)) & (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
    inside &= gt_valid[:, None, :]
    # only the agents some camera sees add to a target (the others' Gaussians are masked to 0): the
    # (B, N, M, h, w) maps below over those alone, not over the M padded slots (12 of 64 on `small`)
    seen = inside.any(dim=1).any(dim=0)  # (M,)
    if not seen.all():
        keep = torch.nonzero(seen).squeeze(1) if seen.any() else seen.new_zeros(1, dtype=torch.long)
        gt_boxes, gt_labels, inside = gt_boxes[:, keep], gt_labels[:, keep], inside[..., keep]
        uv, depth, cu, cv = uv[:, :, keep], depth[..., keep], cu[..., keep], cv[..., keep]
    fx = focal_x(ego_to_image)  # (B, N)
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
    heat = (gauss.unsqueeze(3) * onehot[:, None, :, :, None, None]).amax(dim=2)
    centre = at_centre.any(dim=2)
    # depth: the nearest agent whose Gaussian covers the cell (at a centre cell: the nearest centred there)
    agent_log_depth = depth.clamp_min(MIN_TARGET_DEPTH_M).log()[..., None, None]  # (B, N, M, 1, 1)
    covers = (gauss >= DEPTH_TARGET_MIN_HEAT) & inside[..., None, None]
    covers = torch.where(centre.unsqueeze(2), at_centre, covers)  # a centre cell belongs to its centred agents
    log_depth = torch.where(covers, agent_log_depth, torch.full_like(gauss, float("inf"))).amin(dim=2)
    depth_cells = covers.any(dim=2)
    log_depth = torch.where(depth_cells, log_depth, torch.zeros_like(log_depth))
    # the sub-cell position of the nearest agent centred in the cell
    nearest = at_centre & (log_depth.unsqueeze(2) == agent_log_depth)
    frac = torch.stack([cu - cu.floor(), cv - cv.floor()], dim=2)  # (B, N, 2, M)
    weight = nearest.to(frac.dtype)
    weight = weight / weight.sum(dim=2, keepdim=True).clamp_min(1)  # ties of equal depth: their mean
    offset = torch.einsum("bncm,bnmhw->bnchw", frac, weight)
    return HeatmapTargets(heat, centre, depth_cells, log_depth, offset)


def heatmap_loss(pred: ImageAuxOutput, target: HeatmapTargets) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """CenterNet focal loss of the heatmap (per centre cell), L1 of log depth (per depth cell) and of
    the sub-cell offset (per centre cell)."""
    p = pred.heat.sigmoid().clamp(1e-4, 1 - 1e-4)
    pos = target.heat >= 1.0
    pos_loss = -((1 - p) ** 2 * p.log())[pos].sum()
    neg_loss = -((1 - target.heat) ** 4 * p**2 * (1 - p).log())[~pos].sum()
    num = target.centre.sum()
    depth = batch_div((pred.depth - target.log_depth).abs()[target.depth_cells].sum(), target.depth_cells.sum(),
                      min_count=1)
    off = (pred.offset - target.offset).abs().sum(dim=2)[target.centre].sum()
    return batch_div(pos_loss + neg_loss, num, min_count=1), depth, batch_div(off, num, min_count=1)


@dataclass
class LampCueTargets:
    """Targets of ``ImageAuxOutput.lamp`` on an (h, w) map of N cameras for B samples.

    Attributes:
        classes: (B, N, 3, h, w) int64, per cue attribute the class of the cell's agent (0 elsewhere).
        known: (B, N, 3, h, w) bool, the cells with a target for that attribute.
    """

    classes: torch.Tensor
    known: torch.Tensor


@torch.no_grad()
def lamp_cue_targets(gt_boxes: torch.Tensor, gt_labels: torch.Tensor, gt_valid: torch.Tensor,
                     gt_cues: torch.Tensor, gt_cues_valid: torch.Tensor, ego_to_image: torch.Tensor,
                     image_hw: tuple[int, int], map_hw: tuple[int, int]) -> LampCueTargets:
    """The lamp target of one frame of B samples (the module docstring).

    Args:
        gt_boxes: (B, M, 9) ego-frame boxes.  gt_labels: (B, M).  gt_valid: (B, M).
        gt_cues, gt_cues_valid: (B, M, 3) (FrameBatch's).  ego_to_image: (B, N, 3, 4).
        image_hw: (H, W) [px].  map_hw: (h, w) of the finest level.
    """
    (b, m), n, (h, w), a = gt_valid.shape, ego_to_image.shape[1], map_hw, gt_cues.shape[-1]
    classes = gt_cues.new_zeros(b * n * h * w, a)
    known = torch.zeros(b * n * h * w, a, dtype=torch.bool, device=gt_cues.device)

    def shaped(t: torch.Tensor) -> torch.Tensor:  # (B*N*h*w, 3) rows -> (B, N, 3, h, w)
        return t.reshape(b, n, h, w, a).permute(0, 1, 4, 2, 3)

    if m == 0:
        return LampCueTargets(shaped(classes), shaped(known))
    units = gt_boxes.new_tensor(BOX_KEYPOINTS)  # (K, 3)
    points = box_keypoints(gt_boxes[..., :3], encode_boxes(gt_boxes), units.expand(b, m, -1, -1))  # (B, M, K, 3)
    of_class = gt_boxes.new_zeros(len(LAMP_KEYPOINTS), len(units), dtype=torch.bool)  # which points each class uses
    for label, kps in enumerate(LAMP_KEYPOINTS):
        of_class[label, list(kps)] = True
    use = of_class[gt_labels.clamp(0, len(LAMP_KEYPOINTS) - 1)] & (gt_valid & gt_cues_valid.any(-1))[..., None]
    uv, depth = project_points(points.flatten(1, 2), ego_to_image)  # (B, N, M*K, 2), (B, N, M*K)
    su, sv = image_hw[1] / w, image_hw[0] / h
    cj, ci = (uv[..., 0] / su).floor(), (uv[..., 1] / sv).floor()
    # each point's radius [cells]: LAMP_TARGET_RADIUS_M at its depth
    radius = (LAMP_TARGET_RADIUS_M * focal_x(ego_to_image)[..., None] / depth.clamp_min(MIN_TARGET_DEPTH_M) / su).ceil()
    radius = radius.clamp(LAMP_TARGET_MIN_CELLS, LAMP_TARGET_MAX_CELLS)  # (B, N, M*K)
    steps = torch.arange(-LAMP_TARGET_MAX_CELLS, LAMP_TARGET_MAX_CELLS + 1, device=uv.device, dtype=uv.dtype)
    dj, di = steps.repeat(len(steps)), steps.repeat_interleave(len(steps))  # (R,) each: the square
    jj, ii = cj[..., None] + dj, ci[..., None] + di  # (B, N, M*K, R)
    ok = (depth > max(MIN_TARGET_DEPTH_M, MIN_DEPTH_M)) & use.flatten(1)[:, None, :]
    ok = ok[..., None] & (dj.abs().maximum(di.abs()) <= radius[..., None])
    ok &= (jj >= 0) & (jj < w) & (ii >= 0) & (ii < h)
    bi, ni, pi, ri = torch.nonzero(ok, as_tuple=True)
    cell = ((bi * n + ni) * h + ii[bi, ni, pi, ri].long()) * w + jj[bi, ni, pi, ri].long()
    # where several agents reach a cell, the one whose centre is nearest (what it shows there: a car's
    # hidden front lamps lie behind its own rear, and behind a car ahead's rear lamps too)
    mi = pi // len(units)
    dep = project_points(gt_boxes[..., :3], ego_to_image)[1][bi, ni, mi]
    nearest = dep.new_full((b * n * h * w,), float("inf")).scatter_reduce(0, cell, dep, "amin")
    win = dep == nearest[cell]
    cell, bi, mi = cell[win], bi[win], mi[win]
    classes[cell] = gt_cues[bi, mi]
    known[cell] = gt_cues_valid[bi, mi]
    return LampCueTargets(shaped(classes), shaped(known))


def lamp_cue_loss(logits: torch.Tensor, target: LampCueTargets, class_weights: list[torch.Tensor]) -> torch.Tensor:
    """Per attribute the class-weighted cross-entropy of (B, N, NUM_CUE_LOGITS, h, w) ``logits`` over
    its target cells (their weighted mean), summed over the attributes."""
    total = logits.new_zeros(())
    for k, (part, weights) in enumerate(zip(cue_logit_slices(), class_weights)):
        cells = target.known[:, :, k]
        x = logits[:, :, part].permute(0, 1, 3, 4, 2)[cells]  # (C, classes)
        y = target.classes[:, :, k][cells]
        weights = weights.to(x)
        if active():  # the weighted mean over the global batch
            ce = F.cross_entropy(x, y, weight=weights, reduction="none")
            total = total + batch_div(ce.sum(), weights[y].sum())
        elif len(y):
            total = total + F.cross_entropy(x, y, weight=weights)
    return total


@torch.no_grad()
def heatmap_proposals(pred: ImageAuxOutput, ego_to_image: torch.Tensor, image_hw: tuple[int, int],
                      num: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The ``num`` strongest heatmap peaks of all cameras lifted to 3D ego points with their depth.

    A peak is a cell that is the maximum of its 3x3 neighbourhood (CenterNet's NMS). Its centre
    (u, v) = stride * (cell + predicted offset) [px] at depth d (along the optical axis) is the ego
    point X with P [X, 1] = d (u, v, 1): X = M^-1 (d (u, v, 1) - p) for P = [M | p].

    Args:
        pred: the head's output.  ego_to_image: (B, N, 3, 4).
    Returns:
        points: (B, num, 3) ego points [m];  scores: (B, num) peak probabilities;
        index: (B, num) flat index n * h * w + i * w + j of each peak's cell.
    """
    b, n, _, h, w = pred.heat.shape
    score = pred.heat.sigmoid().amax(dim=2)  # (B, N, h, w)
    peak = score == F.max_pool2d(score.flatten(0, 1), 3, 1, 1).reshape(b, n, h, w)
    flat = torch.where(peak, score, torch.zeros_like(score)).flatten(1)  # (B, N*h*w)
    scores, index = flat.topk(min(num, flat.shape[1]), dim=1)
    cam, cell = index // (h * w), index % (h * w)
    i, j = cell // w, cell % w
    su, sv = image_hw[1] / w, image_hw[0] / h
    d = pred.depth.flatten(1).gather(1, index).exp()
    off = pred.offset.transpose(1, 2).flatten(2)  # (B, 2, N*h*w)
    du, dv = off[:, 0].gather(1, index), off[:, 1].gather(1, index)
    pix = torch.stack([(j + du) * su * d, (i + dv) * sv * d, d], dim=-1)  # (B, num, 3)
    P = ego_to_image.gather(1, cam[..., None, None].expand(-1, -1, 3, 4))  # (B, num, 3, 4)
    points = torch.linalg.solve(P[..., :3].double(), (pix.double() - P[..., 3].double()).unsqueeze(-1)).squeeze(-1)
    return points.to(pred.heat.dtype), scores, index
