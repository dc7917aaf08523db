"""Regression (min-of-K, "variety loss") trajectory decoder (paper Appendix B, regression-based).

A 2-layer MLP maps each agent query to K trajectories of T steps and K mode logits. The MLP
predicts per-step displacements that are summed along time, so an untrained decoder already gives
smooth paths starting at the agent. Training (for each matched agent with ground truth s):

    d_k   = mean_t ||s_t - s^(k)_t||            over the valid steps (the paper sums; mean keeps
                                                 partial futures comparable)
    k*    = argmin_k d_k
    L_reg = mean_t SmoothL1(s_t, s^(k*)_t)      (in the prediction frame)
    L_mode = CrossEntropy(mode_logits, k*)
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vip3d.config import PredictionConfig
from vip3d.distributed import active, batch_mean
from vip3d.model.decoders.base import (AgentContext, TrajectoryDecoder, TrajectoryOutput, TrajectoryTarget,
                                       to_agent, to_ego)


class RegressionDecoder(TrajectoryDecoder):
    """K trajectories straight from an MLP; loss on the closest mode only."""

    def __init__(self, cfg: PredictionConfig):
        super().__init__()
        self.cfg = cfg
        self.num_modes = cfg.num_modes
        self.future_steps = cfg.future_steps
        c = cfg.hidden_dim
        self.traj_mlp = nn.Sequential(nn.Linear(c, 2 * c), nn.ReLU(), nn.Linear(2 * c, cfg.num_modes * cfg.future_steps * 2))
        self.mode_mlp = nn.Sequential(nn.Linear(c, c), nn.ReLU(), nn.Linear(c, cfg.num_modes))

    def forward(self, ctx: AgentContext) -> TrajectoryOutput:
        """(B, Q, C) agent features -> trajectories (B, Q, K, T, 2) [m, ego] and logits (B, Q, K)."""
        b, q, _ = ctx.features.shape
        steps = self.traj_mlp(ctx.features).reshape(b, q, self.num_modes, self.future_steps, 2)
        local = steps.cumsum(dim=3)  # (B, Q, K, T, 2), displacements -> positions
        ego = to_ego(local, ctx.centre_xy, ctx.yaw, self.cfg.frame)
        return TrajectoryOutput(trajectories=ego, mode_logits=self.mode_mlp(ctx.features), local=local)

    def loss(self, out: TrajectoryOutput, target: TrajectoryTarget) -> dict[str, torch.Tensor]:
        """``{"reg": min-of-K smooth L1, "mode": mode cross entropy}`` averaged over the A agents."""
        if target.batch_index.numel() == 0 and not active():
            zero = out.local.new_zeros(())
            return {"reg": zero, "mode": zero}
        pred = out.local[target.batch_index, target.query_index]  # (A, K, T, 2)
        logits = out.mode_logits[target.batch_index, target.query_index]  # (A, K)
        gt = to_agent(target.future, target.centre_xy, target.yaw, self.cfg.frame)  # (A, T, 2)
        valid = target.future_valid.to(pred.dtype)  # (A, T)
        steps = valid.sum(dim=1).clamp_min(1.0)  # (A,)
        dist = torch.linalg.norm(pred - gt[:, None], dim=-1)  # (A, K, T)
        ade = (dist * valid[:, None]).sum(-1) / steps[:, None]  # (A, K)
        best = ade.detach().argmin(dim=1)  # (A,)
        chosen = pred[torch.arange(pred.shape[0], device=pred.device), best]  # (A, T, 2)
        reg = (F.smooth_l1_loss(chosen, gt, reduction="none").sum(-1) * valid).sum(-1) / steps
        if active():
            return {"reg": batch_mean(reg), "mode": batch_mean(F.cross_entropy(logits, best, reduction="none"))}
        return {"reg": reg.mean(), "mode": F.cross_entropy(logits, best)}
