"""Goal-based trajectory decoder (TNT-style; paper Appendix B, "Goal-based").

Per agent query a (features (C,)), in the decoder's prediction frame (allocentric or egocentric
offsets, see base.py):
    candidates  g_1..g_N: N_random fixed random points in a disc of radius R (denser near the agent,
                r = R u^2) plus the map vectors' start points within R (TNT takes lane points)
    goal enc    e_n = MLP(g_n)
    probability p_n = sigmoid(MLP([a, e_n]))        L_cls = BCE(p, one-hot of the candidate nearest
                                                      to the GT goal)
    offset      o_n = MLP([a, e_n])                  L_reg = SmoothL1(g_n* + o_n*, GT goal)
    goals       K of g_n + o_n by greedy NMS on p (suppression radius nms_radius_m)
    completion  s^(k) = MLP([a, goal_k]) -> T x 2   L_completion = SmoothL1 on the valid steps, trained
                                                      with the GT goal (teacher forcing)
    L_trajectory = L_cls + L_reg + L_completion
The GT goal is the last valid future position. The [a, e] MLPs are factorised (W_a a + W_e e in the
first layer) so scoring N candidates for Q queries costs one (B, Q, N, C) activation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from vip3d.config import GoalDecoderConfig, PredictionConfig, PredictionFrame
from vip3d.distributed import active, batch_mean
from vip3d.model.decoders.base import (AgentContext, TrajectoryDecoder, TrajectoryOutput, TrajectoryTarget,
                                       to_agent, to_ego)

#: seed of the random goal candidates (fixed: part of the model)
GOAL_SEED = 0


class PairMLP(nn.Module):
    """MLP([a, e]) -> out for every (query, candidate) pair, factorised in the first layer."""

    def __init__(self, agent_dim: int, goal_dim: int, hidden: int, out: int):
        super().__init__()
        self.wa = nn.Linear(agent_dim, hidden)
        self.we = nn.Linear(goal_dim, hidden, bias=False)
        self.out = nn.Sequential(nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out))

    def forward(self, agent: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """agent (B, Q, Ca), goal (B, Q, N, Cg) or (N, Cg) -> (B, Q, N, out)."""
        return self.out(self.wa(agent)[:, :, None] + self.we(goal))


def greedy_nms(points: torch.Tensor, scores: torch.Tensor, k: int,
               radius_m: float) -> tuple[torch.Tensor, torch.Tensor]:
    """K points per (b, q) by greedy NMS. points (B, Q, N, 2), scores (B, Q, N) -> (B, Q, K, 2), (B, Q, K).

    When fewer than K survive the suppression, the best suppressed points fill the rest (so every
    agent gets K goals), in score order.
    """
    s = scores.clone()
    chosen_p, chosen_s = [], []
    fallback = scores.clone()
    for _ in range(k):
        use_fallback = torch.isinf(s).all(dim=-1, keepdim=True) | (s.amax(dim=-1, keepdim=True) < -1e8)
        src = torch.where(use_fallback, fallback, s)
        idx = src.argmax(dim=-1)  # (B, Q)
        p = torch.gather(points, 2, idx[..., None, None].expand(*idx.shape, 1, 2))[:, :, 0]  # (B, Q, 2)
        chosen_p.append(p)
        chosen_s.append(torch.gather(scores, 2, idx[..., None])[..., 0])
        near = torch.linalg.norm(points - p[:, :, None], dim=-1) < radius_m
        s = s.masked_fill(near, -1e9)
        fallback = fallback.scatter(2, idx[..., None], -1e9)
    return torch.stack(chosen_p, dim=2), torch.stack(chosen_s, dim=2)


def last_valid_point(future: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(A, T, 2), (A, T) -> (A, 2) the last valid point (the first point when none is valid)."""
    t = valid.shape[1]
    idx = (t - 1 - torch.flip(valid.long(), dims=[1]).argmax(dim=1)).clamp(0, t - 1)
    return future[torch.arange(future.shape[0]), idx]


def map_points_local(ctx: AgentContext, frame: PredictionFrame) -> tuple[torch.Tensor, torch.Tensor]:
    """Map vector start points in every query's prediction frame: (B, Q, P*S, 2) and valid (B, Q, P*S)."""
    pts = ctx.map_polylines[..., 0:2].flatten(1, 2)  # (B, P*S, 2) ego frame
    valid = ctx.map_vector_valid.flatten(1, 2)  # (B, P*S)
    q = ctx.centre_xy.shape[1]
    local = to_agent(pts[:, None].expand(-1, q, -1, -1), ctx.centre_xy, ctx.yaw, frame)  # (B, Q, P*S, 2)
    return local, valid[:, None].expand(-1, q, -1)


class CompletionMLP(nn.Module):
    """MLP([a, goal]) -> T x 2 trajectory ending near the goal."""

    def __init__(self, agent_dim: int, hidden: int, steps: int):
        super().__init__()
        self.steps = steps
        self.net = nn.Sequential(nn.Linear(agent_dim + 2, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, steps * 2))

    def forward(self, agent: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """agent (..., C), goal (..., 2) -> (..., T, 2): the goal scaled along time plus a learned bend."""
        frac = torch.arange(1, self.steps + 1, device=goal.device, dtype=goal.dtype) / self.steps
        base = goal[..., None, :] * frac[:, None]  # straight line to the goal
        bend = self.net(torch.cat([agent, goal / 10.0], dim=-1)).reshape(*goal.shape[:-1], self.steps, 2)
        return base + bend


@dataclass
class GoalOutput(TrajectoryOutput):
    """TrajectoryOutput plus what the goal losses need.

    Attributes:
        candidates: (B, Q, N, 2) candidate goals [m, prediction frame]; candidate_valid (B, Q, N).
        goal_logits: (B, Q, N) probability logits; offsets (B, Q, N, 2) [m].
        features: (B, Q, C) the agent features (teacher-forced completion in the loss).
    """

    candidates: torch.Tensor | None = None
    candidate_valid: torch.Tensor | None = None
    goal_logits: torch.Tensor | None = None
    offsets: torch.Tensor | None = None
    features: torch.Tensor | None = None


def balanced_bce(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(A,) BCE of the positives plus the mean BCE of the negatives (one positive among N candidates)."""
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none") * valid
    pos = (bce * target).sum(1) / target.sum(1).clamp_min(1)
    neg = (bce * (1 - target)).sum(1) / (valid * (1 - target)).sum(1).clamp_min(1)
    return pos + neg


def completion_loss(traj: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(A,) smooth L1 of (A, T, 2) trajectories on the valid steps (A, T), averaged over them."""
    vf = valid.to(traj.dtype)
    return (F.smooth_l1_loss(traj, gt, reduction="none").sum(-1) * vf).sum(-1) / vf.sum(-1).clamp_min(1)


class GoalDecoder(TrajectoryDecoder):
    """TNT-style: score candidate goals, refine them, pick K by NMS, complete trajectories."""

    def __init__(self, cfg: PredictionConfig, goal: GoalDecoderConfig | None = None):
        super().__init__()
        goal = cfg.goal if goal is None else goal
        self.cfg, self.goal_cfg = cfg, goal
        self.num_modes, self.future_steps = cfg.num_modes, cfg.future_steps
        c = cfg.hidden_dim
        gen = torch.Generator().manual_seed(GOAL_SEED)
        r = goal.radius_m * torch.rand(goal.num_random, generator=gen) ** 2
        a = 2 * math.pi * torch.rand(goal.num_random, generator=gen)
        self.register_buffer("random_goals", torch.stack([r * a.cos(), r * a.sin()], dim=-1))  # (N, 2)
        self.goal_enc = nn.Sequential(nn.Linear(2, c), nn.ReLU(), nn.Linear(c, c))
        self.prob = PairMLP(c, c, c, 1)
        self.offset = PairMLP(c, c, c, 2)
        self.completion = CompletionMLP(c, 2 * c, cfg.future_steps)

    def candidates(self, ctx: AgentContext) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, Q, N, 2) candidate goals in the prediction frame and their validity (B, Q, N)."""
        b, q = ctx.centre_xy.shape[:2]
        rand = self.random_goals[None, None].expand(b, q, -1, -1)
        ok = torch.ones(rand.shape[:3], dtype=torch.bool, device=rand.device)
        if not self.goal_cfg.use_map or ctx.map_polylines.shape[1] == 0:
            return rand, ok
        pts, valid = map_points_local(ctx, self.cfg.frame)
        valid = valid & (torch.linalg.norm(pts, dim=-1) <= self.goal_cfg.radius_m)
        return torch.cat([rand, pts], dim=2), torch.cat([ok, valid], dim=2)

    def score(self, ctx: AgentContext):
        """Candidates (B, Q, N, 2), validity, probability logits (B, Q, N), offsets (B, Q, N, 2)."""
        cand, ok = self.candidates(ctx)
        enc = self.goal_enc(cand / 10.0)
        logits = self.prob(ctx.features, enc)[..., 0].masked_fill(~ok, -1e4)
        return cand, ok, logits, self.offset(ctx.features, enc)

    def forward(self, ctx: AgentContext) -> TrajectoryOutput:
        """K trajectories (B, Q, K, T, 2) [m, ego] through the K NMS-selected goals."""
        cand, ok, logits, offsets = self.score(ctx)
        goals, goal_logits = greedy_nms(cand + offsets, logits, self.num_modes, self.goal_cfg.nms_radius_m)
        local = self.completion(ctx.features[:, :, None].expand(-1, -1, self.num_modes, -1), goals)
        return GoalOutput(to_ego(local, ctx.centre_xy, ctx.yaw, self.cfg.frame), goal_logits, local,
                          cand, ok, logits, offsets, ctx.features)

    def loss(self, out: TrajectoryOutput, target: TrajectoryTarget) -> dict[str, torch.Tensor]:
        """``{"cls", "reg", "completion"}`` on the A matched agents with at least one valid step."""
        zero = out.local.new_zeros(())
        keep = target.future_valid.any(dim=1)
        if not bool(keep.any()) and not active():
            return {"cls": zero, "reg": zero, "completion": zero}
        bi, qi = target.batch_index[keep], target.query_index[keep]
        cand, ok = out.candidates[bi, qi], out.candidate_valid[bi, qi]  # (A, N, 2), (A, N)
        logits, offsets = out.goal_logits[bi, qi], out.offsets[bi, qi]
        gt = to_agent(target.future[keep], target.centre_xy[keep], target.yaw[keep], self.cfg.frame)  # (A, T, 2)
        valid = target.future_valid[keep]
        goal = last_valid_point(gt, valid)  # (A, 2)
        d = torch.linalg.norm(cand - goal[:, None], dim=-1).masked_fill(~ok, float("inf"))
        best = d.argmin(dim=1)  # (A,)
        onehot = F.one_hot(best, cand.shape[1]).to(logits.dtype)
        ar = torch.arange(len(best), device=best.device)
        reg = F.smooth_l1_loss(cand[ar, best] + offsets[ar, best], goal, reduction="none").sum(-1)
        traj = self.completion(out.features[bi, qi], goal)  # teacher forcing: through the GT goal
        return {"cls": batch_mean(balanced_bce(logits, onehot, ok.to(logits.dtype))), "reg": batch_mean(reg),
                "completion": batch_mean(completion_loss(traj, gt, valid))}
