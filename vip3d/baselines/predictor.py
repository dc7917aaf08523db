"""The trajectory-only predictor of the traditional pipeline (and of the Table 2 prediction-input ablations).

Per agent, in its own frame (origin at its current centre, x along its heading; allocentric like
the paper's baselines):
    past      (Tp, 2) centres at the previous Tp keyframes, oldest first, with a valid mask
    attributes class one-hot (2), size (w, l) [m], velocity (2) [m/s]
    map       (P, S, F) the P lane / crosswalk pieces nearest to the agent (vip3d.data.maps)
    query     (C,) the agent's (detached) ViP3D query, only for "trajectories + agent queries"
    cues      (9,) the agent's cue-attribute class probabilities (indicator 4 | brake 2 | head 3)
              averaged over its last ``cue_frames`` keyframes, only with ``cue_frames`` > 0 (a
              hand-picked interface: GT one-hots in training, the detector's cue head at inference)
Architecture: a GRU over the past (x, y, valid) + an MLP of the attributes (+ a projection of the
query, + an MLP of the cues) -> agent vector; a VectorNet-style polyline encoder (per-vector MLP,
max-pool) and one attention of the agent over the polylines; then a decoder: "regression", an MLP -> K x T step
displacements (summed over time) and K mode logits, trained with min-of-K smooth L1 over the valid
future steps + mode cross entropy (the regression decoder's loss, vip3d/model/decoders/regression.py),
or the model's goal-based / heatmap decoders (Table 3 of the paper: traditional with TNT / HOME).
``frame`` "egocentric" replaces the agent's heading by the ego's (Table 4).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from vip3d.baselines.predictor_config import PredictorConfig, PredictorTrainConfig  # noqa: F401 (re-exported)
from vip3d.config import PredictionConfig, PredictionFrame
from vip3d.data.cues import NUM_CUE_LOGITS
from vip3d.errors import UserError
from vip3d.files import atomic_path
from vip3d.model.decoders.base import AgentContext, TrajectoryTarget
from vip3d.model.decoders.goal import GoalDecoder
from vip3d.model.decoders.heatmap import HeatmapDecoder
from vip3d.safe_load import safe_torch_load


@dataclass
class AgentBatch:
    """A agents' predictor inputs (agent frame) and, for training, targets.

    Attributes:
        past: (A, Tp, 2) [m]; past_valid: (A, Tp) bool.
        attrs: (A, 6) = class one-hot (2), w, l [m], vx, vy [m/s, agent frame].
        map: (A, P, S, F); map_valid: (A, P, S) bool.
        query: (A, C) or None.
        future: (A, T, 2) [m, agent frame] or None; future_valid: (A, T) bool or None.
        cues: (A, NUM_CUE_LOGITS) cue vectors (vip3d.data.cues.mean_cues) or None.
    """

    past: torch.Tensor
    past_valid: torch.Tensor
    attrs: torch.Tensor
    map: torch.Tensor
    map_valid: torch.Tensor
    query: torch.Tensor | None = None
    future: torch.Tensor | None = None
    future_valid: torch.Tensor | None = None
    cues: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.past.shape[0]

    def index(self, idx) -> AgentBatch:
        """The agents at ``idx``."""
        pick = lambda x: None if x is None else x[idx]  # noqa: E731
        return AgentBatch(*(pick(getattr(self, f)) for f in self.__dataclass_fields__))


class TrajectoryPredictor(nn.Module):
    """Past trajectory (+ map, + optional query) -> K trajectories in the agent frame."""

    def __init__(self, cfg: PredictorConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.hidden_dim
        self.past_gru = nn.GRU(3, c, batch_first=True)
        self.attr_mlp = nn.Sequential(nn.Linear(6, c), nn.ReLU(), nn.Linear(c, c))
        self.query_proj = nn.Linear(cfg.query_dim, c) if cfg.query_dim else None
        self.cue_mlp = (nn.Sequential(nn.Linear(NUM_CUE_LOGITS, c), nn.ReLU(), nn.Linear(c, c))
                        if cfg.cue_frames else None)
        self.vec_mlp = nn.Sequential(nn.Linear(cfg.map_features, c), nn.ReLU(), nn.Linear(c, c))
        self.attn = nn.MultiheadAttention(c, 4, batch_first=True)
        self.no_map = nn.Parameter(torch.zeros(1, 1, c))
        self.decoder = None
        if cfg.decoder == "regression":
            self.head = nn.Sequential(nn.Linear(2 * c, 2 * c), nn.ReLU(),
                                      nn.Linear(2 * c, cfg.num_modes * cfg.future_steps * 2))
            self.mode = nn.Sequential(nn.Linear(2 * c, c), nn.ReLU(), nn.Linear(c, cfg.num_modes))
        else:
            pcfg = PredictionConfig(hidden_dim=c, num_modes=cfg.num_modes, future_steps=cfg.future_steps,
                                    frame=PredictionFrame.ALLOCENTRIC)  # the inputs are already in our frame
            self.z_proj = nn.Linear(2 * c, c)
            self.decoder = GoalDecoder(pcfg) if cfg.decoder == "goal" else HeatmapDecoder(pcfg)

    def _context(self, b: AgentBatch, z: torch.Tensor):
        """The model decoders' AgentContext: one query per agent, at the origin of its own frame."""
        a = len(b)
        return AgentContext(self.z_proj(z)[:, None], z.new_zeros(a, 1, 2), z.new_zeros(a, 1),
                            z.new_zeros(a, 1, self.cfg.hidden_dim), torch.ones(a, 1, dtype=torch.bool, device=z.device),
                            b.map, b.map_valid)

    def encode(self, b: AgentBatch) -> torch.Tensor:
        """(A, 2C) agent vector: past + attributes (+ query, + cues) and its map context."""
        a = len(b)
        past_in = torch.cat([b.past * b.past_valid[..., None], b.past_valid[..., None].float()], dim=-1)
        _, h = self.past_gru(past_in)
        agent = h[-1] + self.attr_mlp(b.attrs)  # (A, C)
        if self.query_proj is not None:
            if b.query is None:
                raise ValueError("this predictor was built with query inputs; AgentBatch.query is None")
            agent = agent + self.query_proj(b.query)
        if self.cue_mlp is not None:
            if b.cues is None:
                raise ValueError("this predictor was built with cue inputs; AgentBatch.cues is None")
            agent = agent + self.cue_mlp(b.cues)
        vec = self.vec_mlp(b.map[..., :self.cfg.map_features])  # (A, P, S, C)
        vec = vec.masked_fill(~b.map_valid[..., None], -1e4)
        poly = vec.max(dim=2).values  # (A, P, C)
        poly_valid = b.map_valid.any(dim=2)
        keys = torch.cat([self.no_map.expand(a, 1, -1), poly], dim=1)
        mask = torch.cat([poly_valid.new_ones(a, 1), poly_valid], dim=1)
        ctx, _ = self.attn(agent[:, None], keys, keys, key_padding_mask=~mask)
        return torch.cat([agent, ctx[:, 0]], dim=-1)

    def forward(self, b: AgentBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Trajectories (A, K, T, 2) [m, predictor frame] and mode logits (A, K)."""
        z = self.encode(b)
        if self.decoder is not None:
            out = self.decoder(self._context(b, z))
            return out.trajectories[:, 0], out.mode_logits[:, 0]
        k, t = self.cfg.num_modes, self.cfg.future_steps
        traj = self.head(z).reshape(len(b), k, t, 2).cumsum(dim=2)
        return traj, self.mode(z)

    def training_loss(self, b: AgentBatch) -> torch.Tensor:
        """The training loss on a batch with futures."""
        if self.decoder is not None:
            a = len(b)
            out = self.decoder(self._context(b, self.encode(b)))
            target = TrajectoryTarget(torch.arange(a), torch.zeros(a, dtype=torch.long), b.future, b.future_valid,
                                      b.future.new_zeros(a, 2), b.future.new_zeros(a))
            return sum(self.decoder.loss(out, target).values())
        traj, logits = self(b)
        return self.loss(traj, logits, b)

    def loss(self, traj: torch.Tensor, logits: torch.Tensor, b: AgentBatch) -> torch.Tensor:
        """Min-of-K smooth L1 on valid steps + mode cross entropy, averaged over agents."""
        valid = b.future_valid.float()
        steps = valid.sum(1).clamp_min(1.0)
        dist = torch.linalg.norm(traj - b.future[:, None], dim=-1)  # (A, K, T)
        best = ((dist * valid[:, None]).sum(-1) / steps[:, None]).detach().argmin(1)
        chosen = traj[torch.arange(len(best)), best]
        reg = (F.smooth_l1_loss(chosen, b.future, reduction="none").sum(-1) * valid).sum(-1) / steps
        return reg.mean() + F.cross_entropy(logits, best)


def train_predictor(data: AgentBatch, cfg: PredictorConfig,
                    train: PredictorTrainConfig = PredictorTrainConfig(),  # noqa: B008 (frozen: immutable)
                    seed: int = 0, log=None) -> tuple[TrajectoryPredictor, dict]:
    """Fit a TrajectoryPredictor on ``data`` (agents with at least one valid future step)."""
    if len(data) == 0:
        raise UserError("no training agents for the trajectory predictor (empty train split?)")
    if cfg.cue_frames and data.cues is None:
        raise UserError(f"a predictor with cue_frames {cfg.cue_frames} needs training agents with cue vectors "
                        "(gt_training_batch of a SimScenes dataset)")
    torch.manual_seed(seed)
    model = TrajectoryPredictor(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=train.lr, weight_decay=train.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(train.steps, 1), eta_min=train.lr * 0.05)
    gen = torch.Generator().manual_seed(seed)
    t0, losses = time.perf_counter(), []
    model.train()
    step = 0
    for step in range(train.steps):
        idx = torch.randint(0, len(data), (min(train.batch_size, len(data)),), generator=gen)
        b = data.index(idx)
        loss = model.training_loss(b)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if log is not None and step % 200 == 0:
            log(f"predictor step {step}: loss {loss.item():.3f}")
        if train.max_minutes is not None and time.perf_counter() - t0 > 60 * train.max_minutes:
            break
    model.eval()
    return model, {"steps": step + 1, "final_loss": float(np.mean(losses[-50:])), "seconds": time.perf_counter() - t0,
                   "agents": len(data)}


def save_predictor(path, model: TrajectoryPredictor, info: dict | None = None) -> None:
    """Write the predictor (weights + config) atomically."""
    with atomic_path(path) as tmp:
        torch.save({"kind": "vip3d-trajectory-predictor", "config": asdict(model.cfg), "model": model.state_dict(),
                    "info": info or {}}, tmp)


def load_predictor(path, device: str = "cpu") -> TrajectoryPredictor:
    """A predictor written by ``save_predictor`` (eval mode)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: predictor checkpoint not found (train one with `vip3d experiments`)")
    payload = safe_torch_load(path, map_location=device, what="trajectory-predictor checkpoint")
    if not isinstance(payload, dict) or payload.get("kind") != "vip3d-trajectory-predictor":
        raise UserError(f"{path}: not a trajectory-predictor checkpoint")
    model = TrajectoryPredictor(PredictorConfig(**payload["config"]))
    model.load_state_dict(payload["model"])
    return model.to(device).eval()
