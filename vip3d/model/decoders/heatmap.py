"""Heatmap-based trajectory decoder (HOME-style; paper Appendix B, "Heatmap-based").

Per agent query a, in the decoder's prediction frame:
    goals       a dense square grid of points every ``resolution_m`` (the paper samples at 1 m) over
                [-half_size_m, half_size_m]^2 around the agent
    goal enc    e_n = MLP(g_n)
    probability p_n = sigmoid(MLP([a, e_n])): the heatmap
                L_cls = BCE(p, exp(-||g_n - goal||^2 / (2 sigma^2))), a Gaussian target at the GT goal
                (HOME's smoothed target), negatives and the target mass balanced as in goal.py
    goals       K grid points by greedy NMS on p (the paper's simplification of HOME's greedy sampling)
    completion  s^(k) = MLP([a, goal_k]) -> T x 2   L_completion = SmoothL1, teacher-forced (GT goal)
    L_trajectory = L_cls + L_completion             (no offsets: the grid is the output resolution)
"""
from __future__ import annotations

import torch
from torch import nn

from vip3d.config import HeatmapDecoderConfig, PredictionConfig
from vip3d.distributed import active, batch_mean
from vip3d.model.decoders.base import (AgentContext, TrajectoryDecoder, TrajectoryOutput, TrajectoryTarget,
                                       to_agent, to_ego)
from vip3d.model.decoders.goal import (CompletionMLP, GoalOutput, PairMLP, completion_loss, greedy_nms,
                                       last_valid_point)


def goal_grid(cfg: HeatmapDecoderConfig) -> torch.Tensor:
    """(N, 2) grid points [m], row-major over y then x."""
    n = int(round(2 * cfg.half_size_m / cfg.resolution_m)) + 1
    axis = torch.linspace(-cfg.half_size_m, cfg.half_size_m, n)
    yy, xx = torch.meshgrid(axis, axis, indexing="ij")
    return torch.stack([xx.flatten(), yy.flatten()], dim=-1)


class HeatmapDecoder(TrajectoryDecoder):
    """Score a dense grid of goals, pick K by NMS, complete trajectories."""

    def __init__(self, cfg: PredictionConfig, heatmap: HeatmapDecoderConfig | None = None):
        super().__init__()
        heatmap = cfg.heatmap if heatmap is None else heatmap
        self.cfg, self.heat_cfg = cfg, heatmap
        self.num_modes, self.future_steps = cfg.num_modes, cfg.future_steps
        c = cfg.hidden_dim
        self.register_buffer("grid", goal_grid(heatmap))  # (N, 2)
        self.goal_enc = nn.Sequential(nn.Linear(2, c), nn.ReLU(), nn.Linear(c, c))
        self.prob = PairMLP(c, c, c, 1)
        self.completion = CompletionMLP(c, 2 * c, cfg.future_steps)

    def forward(self, ctx: AgentContext) -> TrajectoryOutput:
        """K trajectories (B, Q, K, T, 2) [m, ego]; mode logits are the chosen cells' logits."""
        b, q = ctx.centre_xy.shape[:2]
        logits = self.prob(ctx.features, self.goal_enc(self.grid / 10.0))[..., 0]  # (B, Q, N)
        grid = self.grid[None, None].expand(b, q, -1, -1)
        goals, goal_logits = greedy_nms(grid, logits, self.num_modes, self.heat_cfg.nms_radius_m)
        local = self.completion(ctx.features[:, :, None].expand(-1, -1, self.num_modes, -1), goals)
        ok = torch.ones(logits.shape, dtype=torch.bool, device=logits.device)
        return GoalOutput(to_ego(local, ctx.centre_xy, ctx.yaw, self.cfg.frame), goal_logits, local,
                          grid, ok, logits, None, ctx.features)

    def heatmap_target(self, goal: torch.Tensor) -> torch.Tensor:
        """(A, 2) GT goals -> (A, N) Gaussian target in [0, 1]."""
        d2 = ((self.grid[None] - goal[:, None]) ** 2).sum(-1)
        return torch.exp(-d2 / (2 * self.heat_cfg.sigma_m ** 2))

    def loss(self, out: TrajectoryOutput, target: TrajectoryTarget) -> dict[str, torch.Tensor]:
        """``{"cls", "completion"}`` on the A matched agents with at least one valid step."""
        zero = out.local.new_zeros(())
        keep = target.future_valid.any(dim=1)
        if not bool(keep.any()) and not active():
            return {"cls": zero, "completion": zero}
        bi, qi = target.batch_index[keep], target.query_index[keep]
        gt = to_agent(target.future[keep], target.centre_xy[keep], target.yaw[keep], self.cfg.frame)
        valid = target.future_valid[keep]
        goal = last_valid_point(gt, valid)
        logits = out.goal_logits[bi, qi]  # (A, N)
        tgt = self.heatmap_target(goal)
        bce = nn.functional.binary_cross_entropy_with_logits(logits, tgt, reduction="none")
        # balance: the Gaussian's mass against the (many) far cells
        w_pos = tgt / tgt.sum(1, keepdim=True).clamp_min(1e-6)
        w_neg = (1 - tgt) / (1 - tgt).sum(1, keepdim=True).clamp_min(1e-6)
        cls = (bce * (w_pos + w_neg)).sum(1)
        traj = self.completion(out.features[bi, qi], goal)
        return {"cls": batch_mean(cls), "completion": batch_mean(completion_loss(traj, gt, valid))}
