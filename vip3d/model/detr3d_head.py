"""DETR3D head (Wang et al., 2021): 3D reference points -> multi-camera feature sampling -> boxes.

Per decoder layer l, for each query with reference point r (ego frame [m]):

    q   = LN(q + SelfAttn(q + pos, q + pos, q))                 query interaction (tracks + newborns)
    p_n = ego_to_image[n] @ [r, 1];  (u, v) = p_n[:2] / p_n[2]    project into every camera n
    valid_n = p_n[2] > eps  and  (u, v) inside the image
    f_n = sum_levels w_level(q) * grid_sample(F_level[n], (u, v))   bilinear, per FPN level
    q   = LN(q + W_o (sum_n valid_n f_n / max(1, sum_n valid_n)) + PosEnc(r))
    q   = LN(q + FFN(q))
    code_l = RegBranch_l(q);  centre_l = sigmoid(logit(r_norm) + code_l[:3])  (refinement)
    r  <- centre_l, detached (DETR3D refines iteratively but stops the gradient between layers)

``pos`` is an MLP of the normalised reference point, so a track query's position embedding moves
with its propagated reference point.

With ``HeadConfig.keypoints`` a query samples K points instead of its centre r: the fixed
``BOX_KEYPOINTS`` of the previous layer's box (centre, the four lamp corners, the top) and
``LEARNED_KEYPOINTS`` offsets it predicts itself (Sparse4D's learnable keypoints), all in box units
(x along the length, y along the width, z up) rotated by the box's yaw; the K sampled features are
concatenated before W_o, so that which point saw what (the left or the right lamp) survives. The
first layer has no box yet: its points all lie on r. Why: the lamps sit 1.5-2.5 m from a car's
centre, 2-3 px at 20 m on a 400 px camera, and a pedestrian's head well above its centre.

With ``HeadConfig.lamp_window`` R > 0 the head also pools the finest FPN level into a map of soft
local maxima, once per frame: each cell the mean of a 1x1 projection W_v f of the (2R+1)^2 cells
around it weighted by softmax(s), s = S tanh(W_s f / S) a learned score per channel group
(``LampWindow``; WINDOW_DIM channels), and each lamp corner and the top (``WINDOW_KEYPOINTS``)
also samples that map; a zero-initialised W_w per layer adds what they read beside W_o's term, so a
model started from weights without the window detects exactly as they do. Why: the keypoints of a
detected box miss the lamps by the box's error (~0.65 m, 6-12 px at 15-30 m against a 3-12 px
lamp; results/perception/README.md), where the finest level at the true lamp still holds the lit
indicator.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from vip3d.config import HeadConfig
from vip3d.data.cues import NUM_CUE_LOGITS
from vip3d.model.boxes import CODE_DIM

#: points closer than this to the camera plane are "behind" it [m].
MIN_DEPTH_M = 0.1
#: (x_min, y_min, z_min, x_max, y_max, z_max) of the reference points, ego frame [m]: ground at z = 0
#: (nuScenes' ego origin), so z spans -1..3 m with mid height 1 m, about where box centres are
#: (DETR3D's -5..3 is in the LiDAR frame, 1.8 m up: in the ego frame it would sample below the road)
PC_RANGE = (-51.2, -51.2, -1.0, 51.2, 51.2, 3.0)
#: points per query sampled at learned offsets from its box (box units, Sparse4D's), with keypoints
LEARNED_KEYPOINTS = 2


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """logit(x), clamped away from 0 and 1."""
    x = x.clamp(eps, 1 - eps)
    return torch.log(x / (1 - x))


def project_points(points_ego: torch.Tensor, ego_to_image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project ego points into every camera.

    Args:
        points_ego: (B, Q, 3) [m].
        ego_to_image: (B, N, 3, 4) K @ inv(T_ego_cam)[:3].
    Returns:
        uv: (B, N, Q, 2) pixels of the (resized) image; meaningless where depth <= 0.
        depth: (B, N, Q) z along each optical axis [m].
    """
    homo = torch.cat([points_ego, torch.ones_like(points_ego[..., :1])], dim=-1)  # (B, Q, 4)
    cam = torch.einsum("bnij,bqj->bnqi", ego_to_image, homo)  # (B, N, Q, 3)
    depth = cam[..., 2]
    uv = cam[..., :2] / depth.clamp_min(MIN_DEPTH_M).unsqueeze(-1)
    return uv, depth


#: fixed keypoints in box units (x along the length, y along the width, z along the height, from the
#: centre): the centre, the four corners at lamp height (indicators, brake and tail lights), the top.
BOX_KEYPOINTS = ((0.0, 0.0, 0.0), (0.5, 0.5, -0.1), (0.5, -0.5, -0.1), (-0.5, 0.5, -0.1), (-0.5, -0.5, -0.1),
                 (0.0, 0.0, 0.4))


def box_keypoints(centre: torch.Tensor, codes: torch.Tensor | None, units: torch.Tensor) -> torch.Tensor:
    """(B, Q, K, 3) ego points [m] of keypoints ``units`` (B, Q, K, 3) [box units] of each query's box.

    ``centre`` (B, Q, 3) [m]; ``codes`` (B, Q, 10) give the size and yaw (None: a box of size 0, every
    point on its centre).
    """
    if codes is None:
        return centre.unsqueeze(2).expand(-1, -1, units.shape[2], -1)
    w, l, h = codes[..., 3:6].clamp(-3.0, 3.0).exp().unbind(-1)  # (B, Q) each; an untrained log size can be huge
    yaw = torch.atan2(codes[..., 6], codes[..., 7])
    lx, ly, lz = units[..., 0] * l[..., None], units[..., 1] * w[..., None], units[..., 2] * h[..., None]
    cos, sin = yaw.cos()[..., None], yaw.sin()[..., None]
    offset = torch.stack([cos * lx - sin * ly, sin * lx + cos * ly, lz], dim=-1)
    return centre.unsqueeze(2) + offset


def sample_multiview(
    features: list[torch.Tensor], points_ego: torch.Tensor, ego_to_image: torch.Tensor,
    image_hw: tuple[int, int], level_weights: torch.Tensor,
) -> torch.Tensor:
    """Bilinear features at the projections of ``points_ego``, averaged over the views that see them.

    The values of ``F.grid_sample`` (bilinear, zero padding, align_corners=False) summed over the
    levels with their weights, but taken only at the A (sample, camera, point) pairs where the camera
    sees the point (1-2 of 6 cameras for most points): each tap is a row of the channels-last map,
    and a pair's four taps one weighted ``F.embedding_bag``, forward and backward (gradients reach
    the features, the points and the level weights as through grid_sample).

    Args:
        features: per FPN level (B, N, C, h, w) (channels-last memory: the rows are a view).
        points_ego: (B, Q, 3) [m].
        ego_to_image: (B, N, 3, 4).
        image_hw: (H, W) of the images ``ego_to_image`` maps into [px].
        level_weights: (B, Q, L) non-negative weight of each level per query.
    Returns:
        (B, Q, C) sampled features (zeros for a point no camera sees).
    """
    b, n = ego_to_image.shape[:2]
    q, c = points_ego.shape[1], features[0].shape[2]
    h_img, w_img = image_hw
    uv, depth = project_points(points_ego, ego_to_image)
    # grid_sample's normalised coordinates: -1 / +1 are the outer pixel edges, u = 0 / u = W
    grid = torch.stack([uv[..., 0] / w_img * 2 - 1, uv[..., 1] / h_img * 2 - 1], dim=-1)  # (B, N, Q, 2)
    valid = (depth > MIN_DEPTH_M) & (grid.abs() <= 1).all(dim=-1)  # (B, N, Q)
    bi, ni, qi = torch.nonzero(valid, as_tuple=True)  # (A,) each
    g, weights = grid[bi, ni, qi], level_weights[bi, qi]  # (A, 2), (A, L)
    sampled = points_ego.new_zeros(len(bi), c)
    for level, feat in enumerate(features):
        h, w = feat.shape[-2:]
        x, y = ((g[:, 0] + 1) * w - 1) / 2, ((g[:, 1] + 1) * h - 1) / 2  # [cells], 0 at the first cell's centre
        x0, y0 = x.floor(), y.floor()
        fx, fy = x - x0, y - y0
        x0, y0 = x0.long(), y0.long()
        xs = torch.stack([x0, x0 + 1, x0, x0 + 1], dim=1)  # (A, 4) the four taps
        ys = torch.stack([y0, y0, y0 + 1, y0 + 1], dim=1)
        tap_w = torch.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], dim=1)
        tap_w = tap_w * ((xs >= 0) & (xs < w) & (ys >= 0) & (ys < h))  # zero padding beyond the map
        rows = ((bi * n + ni)[:, None] * h + ys.clamp(0, h - 1)) * w + xs.clamp(0, w - 1)
        cells = feat.permute(0, 1, 3, 4, 2).reshape(b * n * h * w, c)  # (B*N*h*w, C)
        taps = F.embedding_bag(rows, cells, per_sample_weights=tap_w.to(cells.dtype), mode="sum")  # (A, C)
        sampled = sampled + taps * weights[:, level, None]
    total = points_ego.new_zeros(b * q, c).index_add(0, bi * q + qi, sampled)
    return (total / valid.sum(dim=1).clamp_min(1).reshape(b * q, 1)).reshape(b, q, c)


#: the keypoints (indices into BOX_KEYPOINTS) that read the lamp window with ``HeadConfig.lamp_window``:
#: the four lamp corners and the top (a pedestrian's head)
WINDOW_KEYPOINTS = (1, 2, 3, 4, 5)
#: channels of the lamp window's map (a 1x1 projection of the finest level) and its groups, each
#: pooled by its own score
WINDOW_DIM, WINDOW_GROUPS = 32, 4
#: bound S of the window's scores: softmax weights within a window stay within e^(2S) of each other
WINDOW_SCORE_MAX = 10.0


class LampWindow(nn.Module):
    """(B, N, C, h, w) finest FPN level -> (B, N, WINDOW_DIM, h, w): a 1x1 projection of it, each cell
    the softmax-weighted mean of the (2R+1)^2 cells around it (cells past the map's edge left out),
    weights from a learned score per channel group: a learned, soft max-pool that a keypoint a few
    cells off the lamp still reads."""

    def __init__(self, c: int, radius: int, dim: int = WINDOW_DIM, groups: int = WINDOW_GROUPS):
        super().__init__()
        if dim % groups:
            raise ValueError(f"LampWindow: {dim} channels do not split into {groups} groups")
        self.radius, self.groups = radius, groups
        self.value = nn.Conv2d(c, dim, 1)
        self.score = nn.Conv2d(c, groups, 1)

    def box_sum(self, x: torch.Tensor) -> torch.Tensor:
        """Sum over the (2R+1)^2 window of each cell, zeros past the edge (separable: rows, then columns)."""
        side, r = 2 * self.radius + 1, self.radius
        x = F.avg_pool2d(x, (1, side), stride=1, padding=(0, r))
        return F.avg_pool2d(x, (side, 1), stride=1, padding=(r, 0)) * side * side

    def forward(self, finest: torch.Tensor) -> torch.Tensor:
        b, n, c, h, w = finest.shape
        x = finest.reshape(b * n, c, h, w).float()
        score = WINDOW_SCORE_MAX * torch.tanh(self.score(x) / WINDOW_SCORE_MAX)  # (B*N, G, h, w)
        weight = torch.exp(score - score.amax(dim=(2, 3), keepdim=True).detach())  # in (e^-2S, 1]
        value = self.value(x)
        per = value.shape[1] // self.groups
        total = self.box_sum(weight.repeat_interleave(per, dim=1) * value)
        norm = self.box_sum(weight).repeat_interleave(per, dim=1)
        return (total / norm).reshape(b, n, -1, h, w).to(finest.dtype)


class DecoderLayer(nn.Module):
    """Self-attention among queries, multi-view feature sampling, FFN (post-norm, as in DETR3D)."""

    def __init__(self, cfg: HeadConfig, num_levels: int):
        super().__init__()
        c = cfg.hidden_dim
        self.self_attn = nn.MultiheadAttention(c, cfg.num_heads, batch_first=True)
        self.norm1 = nn.LayerNorm(c)
        self.level_weights = nn.Linear(c, num_levels)
        self.num_learned = LEARNED_KEYPOINTS if cfg.keypoints else 0
        self.num_points = len(BOX_KEYPOINTS) + self.num_learned if cfg.keypoints else 1
        if cfg.keypoints:
            self.register_buffer("fixed_keypoints", torch.tensor(BOX_KEYPOINTS), persistent=False)
        if self.num_learned:
            self.keypoint_offsets = nn.Linear(c, 3 * self.num_learned)
            nn.init.zeros_(self.keypoint_offsets.weight)
            with torch.no_grad():  # spread over the box at the start, as Sparse4D's
                self.keypoint_offsets.bias.copy_(torch.linspace(-1.0, 1.0, 3 * self.num_learned))
        self.out_proj = nn.Linear(c * self.num_points, c)
        self.lamp_window = nn.Linear(len(WINDOW_KEYPOINTS) * WINDOW_DIM, c) if cfg.lamp_window else None
        if self.lamp_window is not None:  # silent at the start: weights without the window detect unchanged
            nn.init.zeros_(self.lamp_window.weight)
            nn.init.zeros_(self.lamp_window.bias)
        self.pos_enc = nn.Sequential(nn.Linear(3, c), nn.LayerNorm(c), nn.ReLU(), nn.Linear(c, c))
        self.norm2 = nn.LayerNorm(c)
        self.ffn = nn.Sequential(nn.Linear(c, cfg.ffn_dim), nn.ReLU(), nn.Linear(cfg.ffn_dim, c))
        self.norm3 = nn.LayerNorm(c)

    def forward(self, query, query_pos, ref_norm, ref_ego, features, ego_to_image, image_hw, pad_mask, box_codes=None,
                window=None):
        """(B, Q, C) queries -> (B, Q, C); ``pad_mask`` (B, Q) True marks padded (ignored) slots;
        ``box_codes`` (B, Q, 10): the previous layer's boxes, where keypoints are sampled (None: none yet);
        ``window``: the head's LampWindow map (B, N, WINDOW_DIM, h, w), with ``HeadConfig.lamp_window``."""
        qk = query + query_pos
        attn, _ = self.self_attn(qk, qk, query, key_padding_mask=pad_mask, need_weights=False)
        query = self.norm1(query + attn)
        weights = self.level_weights(query).sigmoid()  # (B, Q, L)
        b, q = query.shape[:2]
        if self.num_points == 1:
            sampled = sample_multiview(features, ref_ego, ego_to_image, image_hw, weights)
        else:
            units = self.fixed_keypoints.expand(b, q, -1, -1)
            if self.num_learned:
                learned = torch.tanh(self.keypoint_offsets(query)).view(b, q, self.num_learned, 3)
                units = torch.cat([units, learned], dim=2)
            points = box_keypoints(ref_ego, box_codes, units)  # (B, Q, K, 3)
            k = points.shape[2]
            sampled = sample_multiview(features, points.reshape(b, q * k, 3), ego_to_image, image_hw,
                                       weights.repeat_interleave(k, dim=1))
            sampled = sampled.reshape(b, q, k * sampled.shape[-1])  # (B, Q, K*C): each point its own channels
        update = self.out_proj(sampled)
        if self.lamp_window is not None:
            lamps = points[:, :, list(WINDOW_KEYPOINTS)].reshape(b, -1, 3)
            read = sample_multiview([window], lamps, ego_to_image, image_hw, lamps.new_ones(b, lamps.shape[1], 1))
            update = update + self.lamp_window(read.reshape(b, q, -1))
        query = self.norm2(query + update + self.pos_enc(ref_norm))
        return self.norm3(query + self.ffn(query))


@dataclass
class HeadOutput:
    """What the head predicts for Q queries of B frames.

    Attributes:
        logits: (L, B, Q, num_classes) class logits per decoder layer (sigmoid / focal).
        codes: (L, B, Q, 10) box codes per layer (x, y, z [m], log w, log l, log h, sin, cos, vx, vy).
        query: (B, Q, C) last layer's query features (the agent queries).
        ref_ego: (B, Q, 3) last layer's refined centre [m], detached (the next frame's reference).
        quality: (L, B, Q) localisation-quality logits per layer (``HeadConfig.quality_branch``), else None.
        cues: (B, Q, NUM_CUE_LOGITS) cue-attribute logits of the last layer (``HeadConfig.cue_head``;
            vip3d/data/cues.py says which slice is which attribute), else None.
    """

    logits: torch.Tensor
    codes: torch.Tensor
    query: torch.Tensor
    ref_ego: torch.Tensor
    quality: torch.Tensor | None = None
    cues: torch.Tensor | None = None


class DETR3DHead(nn.Module):
    """Decoder layers with iterative reference-point refinement, class and box branches per layer."""

    def __init__(self, cfg: HeadConfig, num_levels: int):
        super().__init__()
        self.cfg = cfg
        c = cfg.hidden_dim
        self.register_buffer("pc_min", torch.tensor(PC_RANGE[:3]), persistent=False)
        self.register_buffer("pc_size", torch.tensor(PC_RANGE[3:]) - torch.tensor(PC_RANGE[:3]), persistent=False)
        self.layers = nn.ModuleList(DecoderLayer(cfg, num_levels) for _ in range(cfg.num_layers))
        self.lamp_window = LampWindow(c, cfg.lamp_window) if cfg.lamp_window else None
        self.query_pos = nn.Sequential(nn.Linear(3, c), nn.ReLU(), nn.Linear(c, c))
        self.cls_branches = nn.ModuleList(
            nn.Sequential(nn.Linear(c, c), nn.LayerNorm(c), nn.ReLU(), nn.Linear(c, cfg.num_classes))
            for _ in range(cfg.num_layers))
        self.reg_branches = nn.ModuleList(
            nn.Sequential(nn.Linear(c, c), nn.ReLU(), nn.Linear(c, CODE_DIM)) for _ in range(cfg.num_layers))
        self.quality_branches = nn.ModuleList(
            nn.Sequential(nn.Linear(c, c), nn.ReLU(), nn.Linear(c, 1)) for _ in range(cfg.num_layers)
        ) if cfg.quality_branch else None
        self.cue_branch = nn.Sequential(nn.Linear(c, c), nn.ReLU(), nn.Linear(c, NUM_CUE_LOGITS)) if cfg.cue_head else None
        prior = 0.01  # focal-loss prior: start every query as "probably background"
        for branch in self.cls_branches:
            nn.init.constant_(branch[-1].bias, -torch.log(torch.tensor((1 - prior) / prior)).item())
        for branch in self.reg_branches:
            nn.init.zeros_(branch[-1].weight)
            nn.init.zeros_(branch[-1].bias)

    def normalise(self, points_ego: torch.Tensor) -> torch.Tensor:
        """(..., 3) ego [m] -> (..., 3) in [0, 1] over PC_RANGE."""
        return ((points_ego - self.pc_min) / self.pc_size).clamp(0, 1)

    def denormalise(self, points_norm: torch.Tensor) -> torch.Tensor:
        """(..., 3) in [0, 1] -> ego [m]."""
        return points_norm * self.pc_size + self.pc_min

    def forward(self, query, ref_ego, features, ego_to_image, image_hw, pad_mask) -> HeadOutput:
        """Decode B frames' queries.

        Args:
            query: (B, Q, C) query content (track queries first, then newborn detection queries).
            ref_ego: (B, Q, 3) reference points [m, ego frame].
            features: FPN levels, each (B, N, C, h, w).
            ego_to_image: (B, N, 3, 4).
            image_hw: (H, W) [px].
            pad_mask: (B, Q) True for padded slots.
        """
        logits, codes, quality = [], [], []
        ref_norm = self.normalise(ref_ego).detach()
        # the sampling reads rows of channels-last maps: one copy here for maps in another layout
        features = [f.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3) for f in features]
        window = None
        if self.lamp_window is not None:
            window = self.lamp_window(features[0]).permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
        for i, (layer, cls_branch, reg_branch) in enumerate(zip(self.layers, self.cls_branches, self.reg_branches)):
            ref_ego_l = self.denormalise(ref_norm)
            box = codes[-1].detach() if codes else None  # the previous layer's box, for its keypoints
            query = layer(query, self.query_pos(ref_norm), ref_norm, ref_ego_l, features, ego_to_image, image_hw,
                          pad_mask, box, window)
            delta = reg_branch(query)
            centre_norm = torch.sigmoid(inverse_sigmoid(ref_norm) + delta[..., :3])
            codes.append(torch.cat([self.denormalise(centre_norm), delta[..., 3:]], dim=-1))
            logits.append(cls_branch(query))
            if self.quality_branches is not None:
                quality.append(self.quality_branches[i](query)[..., 0])
            ref_norm = centre_norm.detach()
        return HeadOutput(torch.stack(logits), torch.stack(codes), query, self.denormalise(ref_norm),
                          torch.stack(quality) if quality else None,
                          self.cue_branch(query) if self.cue_branch is not None else None)


def grid_reference_points(num_queries: int, cfg: HeadConfig) -> torch.Tensor:
    """(num_queries, 3) normalised reference points on a regular xy grid at mid height (DESIGN: beat random)."""
    side = int(torch.ceil(torch.tensor(num_queries) ** 0.5).item())
    ticks = (torch.arange(side, dtype=torch.float32) + 0.5) / side
    gx, gy = torch.meshgrid(ticks, ticks, indexing="ij")
    pts = torch.stack([gx.flatten(), gy.flatten(), torch.full((side * side,), 0.5)], dim=-1)
    return pts[:num_queries]


def build_head(cfg: HeadConfig, num_levels: int) -> DETR3DHead:
    """The DETR3D head over ``num_levels`` FPN levels."""
    return DETR3DHead(cfg, num_levels)
