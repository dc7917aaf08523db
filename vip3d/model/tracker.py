"""The query tracker: track queries carried from frame to frame (MOTR / MUTR3D style).

Between frame t-1 and t a kept query's reference point r (centre [m], ego frame of t-1) moves with
its velocity v and is carried into the new ego frame:

    r_t = T_{t <- t-1} [r + (v dt, 0), 1],      T_{t <- t-1} = inv(T_global_ego_t) @ T_global_ego_{t-1}
    v_t = R_{t <- t-1} v

A newborn's v is its regressed velocity; a track's v can come from its own displacement between
frames (``track_velocity``), which one image cannot give.

Each track also keeps its last MOTION_FRAMES box centres in the global frame; its motion (``motion``)
is the displacement from the oldest of them to its current centre (``past_offsets`` feeds them to
the prediction with PredictionConfig.motion_input_frames).

Its content is updated by temporal attention over its own memory bank (the last S states,
first in first out) and an FFN (the paper's "query memory bank"):

    q'  = LN(q + Attn(q, [bank, q], [bank, q]));   q'' = LN(q' + FFN(q'));   bank <- bank[1:] + q''

Which queries are kept is decided outside (training: those holding a ground-truth agent, from the
criterion's tracklet-aware assignment; inference: vip3d/track_rules.py, the birth / miss / kill rules).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from vip3d.config import MOTION_FRAMES, PredictionFrame, TrackerConfig
from vip3d.model.decoders.base import to_agent


@dataclass
class TrackState:
    """Track queries of B streams, padded to Qt slots (``valid`` marks the real ones).

    Attributes:
        query: (B, Qt, C) query content after the temporal update (next frame's input).
        ref_ego: (B, Qt, 3) reference point [m] in the ego frame of ``T_global_ego``.
        velocity: (B, Qt, 2) velocity [m/s] in that ego frame (regressed for newborns, from the
            track's displacement after; ``QueryTracker.track_velocity``).
        memory: (B, Qt, S, C) memory bank, oldest first; memory_valid (B, Qt, S).
        valid: (B, Qt) bool.
        track_id: (B, Qt) int64, stable id of each track (inference).
        misses: (B, Qt) int64, consecutive frames missed (inference, track_rules.keep).
        instance: (B, Qt) int64, ground-truth instance the query holds (training; see ``assigned``).
        assigned: (B, Qt) bool, whether ``instance`` is meaningful.
        label: (B, Qt) int64 class of the query's last box (argmax of its class logits).
        T_global_ego: (B, 4, 4) ego -> global of the frame the state was made in (float64).
        timestamp_s: (B,) float64 time of that frame [s].
        started: (B,) bool, False before the first frame (nothing to propagate).
        next_id: (B,) int64, the id the next newborn track receives.
        past_xyz: (B, Qt, H, 3) float64 the track's box centres [m, global frame] in its last H =
            MOTION_FRAMES frames, oldest first, NaN before it existed; past_time_s (B, Qt, H)
            float64 their times [s] (NaN likewise).
    """

    query: torch.Tensor
    ref_ego: torch.Tensor
    velocity: torch.Tensor
    memory: torch.Tensor
    memory_valid: torch.Tensor
    valid: torch.Tensor
    track_id: torch.Tensor
    misses: torch.Tensor
    instance: torch.Tensor
    assigned: torch.Tensor
    label: torch.Tensor
    T_global_ego: torch.Tensor
    timestamp_s: torch.Tensor
    started: torch.Tensor
    next_id: torch.Tensor
    past_xyz: torch.Tensor
    past_time_s: torch.Tensor

    @property
    def num_slots(self) -> int:
        """Qt."""
        return int(self.query.shape[1])


class QueryTracker(nn.Module):
    """Memory-bank temporal attention, propagation and the bookkeeping of track queries."""

    def __init__(self, cfg: TrackerConfig, hidden_dim: int, num_heads: int):
        super().__init__()
        self.cfg = cfg
        self.hidden_dim = hidden_dim
        self.temporal_attn = nn.MultiheadAttention(hidden_dim, num_heads, batch_first=True)
        self.norm1 = nn.LayerNorm(hidden_dim)
        self.ffn = nn.Sequential(nn.Linear(hidden_dim, 2 * hidden_dim), nn.ReLU(), nn.Linear(2 * hidden_dim, hidden_dim))
        self.norm2 = nn.LayerNorm(hidden_dim)

    def initial_state(self, batch_size: int, device: torch.device) -> TrackState:
        """No tracks yet (Qt = 0)."""
        b, c, s = batch_size, self.hidden_dim, self.cfg.memory_bank_size
        long = dict(dtype=torch.long, device=device)
        return TrackState(
            query=torch.zeros(b, 0, c, device=device), ref_ego=torch.zeros(b, 0, 3, device=device),
            velocity=torch.zeros(b, 0, 2, device=device), memory=torch.zeros(b, 0, s, c, device=device),
            memory_valid=torch.zeros(b, 0, s, dtype=torch.bool, device=device),
            valid=torch.zeros(b, 0, dtype=torch.bool, device=device), track_id=torch.zeros(b, 0, **long),
            misses=torch.zeros(b, 0, **long), instance=torch.zeros(b, 0, **long),
            assigned=torch.zeros(b, 0, dtype=torch.bool, device=device), label=torch.zeros(b, 0, **long),
            T_global_ego=torch.eye(4, dtype=torch.float64, device=device).expand(b, 4, 4).clone(),
            timestamp_s=torch.zeros(b, dtype=torch.float64, device=device),
            started=torch.zeros(b, dtype=torch.bool, device=device), next_id=torch.zeros(b, **long),
            past_xyz=torch.zeros(b, 0, MOTION_FRAMES, 3, dtype=torch.float64, device=device),
            past_time_s=torch.zeros(b, 0, MOTION_FRAMES, dtype=torch.float64, device=device),
        )

    @staticmethod
    def propagate(state: TrackState, T_global_ego: torch.Tensor, timestamp_s: torch.Tensor) -> torch.Tensor:
        """(B, Qt, 3) reference points moved by velocity * dt and expressed in the new ego frame [m]."""
        dt = torch.where(state.started, timestamp_s.double() - state.timestamp_s, torch.zeros_like(state.timestamp_s))
        ref = state.ref_ego.double()
        moved = torch.cat([ref[..., :2] + state.velocity.double() * dt[:, None, None], ref[..., 2:]], dim=-1)
        T_new_old = QueryTracker.ego_motion(state, T_global_ego)
        out = torch.einsum("bij,bqj->bqi", T_new_old[:, :3, :3], moved) + T_new_old[:, None, :3, 3]
        return out.to(state.ref_ego.dtype)

    @staticmethod
    def ego_motion(state: TrackState, T_global_ego: torch.Tensor) -> torch.Tensor:
        """(B, 4, 4) float64 T_{t <- t-1}: the state's ego frame -> the ego frame of ``T_global_ego``.

        float64: T_global_ego holds km-scale translations, whose float32 product loses centimetres.
        """
        return torch.linalg.solve(T_global_ego.double(), state.T_global_ego)

    def temporal_update(self, query: torch.Tensor, memory: torch.Tensor, memory_valid: torch.Tensor) -> torch.Tensor:
        """(B, Q, C) queries attended over their own memory bank (B, Q, S, C) -> (B, Q, C)."""
        b, q, s, c = memory.shape
        if q == 0:
            return query
        flat_q = query.reshape(b * q, 1, c)
        keys = torch.cat([memory.reshape(b * q, s, c), flat_q], dim=1)  # the query itself keeps every row attendable
        pad = torch.cat([~memory_valid.reshape(b * q, s), torch.zeros(b * q, 1, dtype=torch.bool, device=query.device)], 1)
        attn, _ = self.temporal_attn(flat_q, keys, keys, key_padding_mask=pad, need_weights=False)
        out = self.norm1(flat_q + attn)
        out = self.norm2(out + self.ffn(out))
        return out.reshape(b, q, c)

    def carry(self, state: TrackState, query: torch.Tensor, centre_ego: torch.Tensor, velocity: torch.Tensor,
              keep: torch.Tensor, track_id: torch.Tensor, misses: torch.Tensor, instance: torch.Tensor,
              assigned: torch.Tensor, T_global_ego: torch.Tensor, timestamp_s: torch.Tensor,
              next_id: torch.Tensor, labels: torch.Tensor | None = None) -> TrackState:
        """The next frame's state from this frame's Q queries, keeping those where ``keep`` (B, Q).

        ``query`` (B, Q, C), ``centre_ego`` (B, Q, 3) and ``velocity`` (B, Q, 2) are this frame's
        outputs, track slots first; the other (B, Q) tensors give each query's bookkeeping
        (``labels``, each query's class, is all 0 when not given). Kept
        queries are packed to the front, the slot count is the largest kept count in the batch
        (capped at max_tracks, oldest tracks first).
        """
        b, q, c = query.shape
        s = self.cfg.memory_bank_size
        qt = state.num_slots
        velocity = self.track_velocity(state, centre_ego, velocity, T_global_ego, timestamp_s)
        # memory of this frame's queries: track slots bring theirs, newborns start empty
        memory = torch.cat([state.memory, query.new_zeros(b, q - qt, s, c)], dim=1)
        memory_valid = torch.cat([state.memory_valid, keep.new_zeros(b, q - qt, s)], dim=1)
        counts = keep.sum(dim=1)
        slots = int(min(int(counts.max()) if b else 0, self.cfg.max_tracks))
        # stable sort puts kept queries first in their original order (tracks before newborns)
        order = torch.sort((~keep).to(torch.int8), dim=1, stable=True).indices[:, :slots]  # (B, slots)
        kept = torch.gather(keep, 1, order)

        def pick(x: torch.Tensor) -> torch.Tensor:
            idx = order.reshape(b, slots, *([1] * (x.dim() - 2))).expand(b, slots, *x.shape[2:])
            return torch.gather(x, 1, idx)

        # this frame's centre joins each query's past (newborns had none), the oldest leaves
        h = MOTION_FRAMES
        nan = float("nan")
        centre_global = torch.einsum("bij,bqj->bqi", T_global_ego[:, :3, :3].double(), centre_ego.detach().double()) \
            + T_global_ego[:, None, :3, 3].double()
        past_xyz = torch.cat([state.past_xyz, centre_global.new_full((b, q - qt, h, 3), nan)], dim=1)
        past_xyz = torch.cat([past_xyz[:, :, 1:], centre_global.unsqueeze(2)], dim=2)
        past_time = torch.cat([state.past_time_s, centre_global.new_full((b, q - qt, h), nan)], dim=1)
        past_time = torch.cat([past_time[:, :, 1:], timestamp_s.double()[:, None, None].expand(b, q, 1)], dim=2)

        new_query = self.temporal_update(pick(query), pick(memory), pick(memory_valid))
        new_memory = torch.cat([pick(memory)[:, :, 1:], new_query.unsqueeze(2)], dim=2)
        new_memory_valid = torch.cat([pick(memory_valid)[:, :, 1:], kept.unsqueeze(2)], dim=2)
        return TrackState(
            query=new_query, ref_ego=pick(centre_ego).detach(), velocity=pick(velocity).detach(),
            memory=new_memory, memory_valid=new_memory_valid & kept.unsqueeze(2), valid=kept,
            track_id=pick(track_id), misses=pick(misses), instance=pick(instance), assigned=pick(assigned) & kept,
            label=pick(torch.zeros_like(track_id) if labels is None else labels),
            T_global_ego=T_global_ego.double(), timestamp_s=timestamp_s.double(),
            started=torch.ones(b, dtype=torch.bool, device=query.device), next_id=next_id,
            past_xyz=pick(past_xyz), past_time_s=pick(past_time),
        )

    @staticmethod
    def motion(state: TrackState, centre_ego: torch.Tensor, T_global_ego: torch.Tensor,
               timestamp_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each track slot's motion up to this frame: from the oldest of its kept centres
        (``past_xyz``) to its current centre, given by ``centre_ego`` (B, Q >= Qt, >= 2) [m, this
        frame's ego frame; track slots first].

        Returns (B, Qt, 2) float64 displacement [m, this ego frame], (B, Qt) float64 the time it
        took [s] and (B, Qt) bool whether the slot is a track with a past (elsewhere both are 0).
        """
        b, qt = state.past_time_s.shape[:2]
        known = torch.isfinite(state.past_time_s)  # (B, Qt, H)
        has_past = known.any(dim=2) & state.valid
        oldest = known.to(torch.int8).argmax(dim=2)  # the first known slot (0 where none)
        start = state.past_xyz.gather(2, oldest[:, :, None, None].expand(b, qt, 1, 3)).squeeze(2)
        start_time = state.past_time_s.gather(2, oldest.unsqueeze(2)).squeeze(2)
        T_ego_global = torch.linalg.inv(T_global_ego.double())
        start_ego = torch.einsum("bij,bqj->bqi", T_ego_global[:, :3, :3], torch.nan_to_num(start)) \
            + T_ego_global[:, None, :3, 3]
        disp = centre_ego[:, :qt, :2].detach().double() - start_ego[..., :2]
        elapsed = timestamp_s.double()[:, None] - torch.nan_to_num(start_time)
        disp = torch.where(has_past.unsqueeze(-1), disp, torch.zeros_like(disp))
        elapsed = torch.where(has_past, elapsed, torch.zeros_like(elapsed))
        return disp, elapsed, has_past

    @staticmethod
    def past_offsets(state: TrackState, centre_ego: torch.Tensor, yaw: torch.Tensor, T_global_ego: torch.Tensor,
                     frames: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Where each query's track was in its last ``frames`` frames, seen from the agent now.

        ``centre_ego`` (B, Q, >= 2) and ``yaw`` (B, Q) are this frame's centres and allocentric
        headings [m, rad; ego frame; track slots first]. Returns (B, Q, frames, 2) float32 offsets
        [m] of the past centres (``past_xyz``, the newest ``frames`` of them, oldest first) from the
        current centre, in the agent's frame (x along ``yaw``), 0 where unknown, and (B, Q, frames)
        bool which are known; detection slots (newborns) have none. Without gradient.
        """
        b, q = yaw.shape
        qt = state.num_slots
        offsets = yaw.new_zeros(b, q, frames, 2)
        known = torch.zeros(b, q, frames, dtype=torch.bool, device=yaw.device)
        if qt == 0 or frames == 0:
            return offsets, known
        past = state.past_xyz[:, :, -frames:]  # (B, Qt, F, 3) global
        known_t = torch.isfinite(past).all(dim=-1) & state.valid.unsqueeze(-1)
        T_ego_global = torch.linalg.inv(T_global_ego.double())
        past_ego = torch.einsum("bij,bqfj->bqfi", T_ego_global[:, :3, :3], torch.nan_to_num(past)) \
            + T_ego_global[:, None, None, :3, 3]
        local = to_agent(past_ego[..., :2], centre_ego[:, :qt, :2].detach().double(),
                         yaw[:, :qt].detach().double(), PredictionFrame.ALLOCENTRIC)
        offsets[:, :qt] = torch.where(known_t.unsqueeze(-1), local, torch.zeros_like(local)).to(offsets.dtype)
        known[:, :qt] = known_t
        return offsets, known

    def track_velocity(self, state: TrackState, centre_ego: torch.Tensor, velocity: torch.Tensor,
                       T_global_ego: torch.Tensor, timestamp_s: torch.Tensor) -> torch.Tensor:
        """(B, Q, 2) velocities [m/s, this ego frame] to carry: the regressed ``velocity`` for newborns;
        for track slots their displacement since the last frame, d = (c_t - T_{t <- t-1} c_{t-1}) / dt,
        as is at a track's first step and blended as w d + (1 - w) R_{t <- t-1} v_{t-1} after
        (w = ``displacement_weight``; 0 keeps the regressed velocity)."""
        qt, w = state.num_slots, self.cfg.displacement_weight
        if qt == 0 or w == 0:
            return velocity
        dt = (timestamp_s.double() - state.timestamp_s).clamp_min(1e-3)[:, None, None]  # (B, 1, 1)
        T_new_old = self.ego_motion(state, T_global_ego)
        prev = torch.einsum("bij,bqj->bqi", T_new_old[:, :3, :3], state.ref_ego.double()) + T_new_old[:, None, :3, 3]
        moved = (centre_ego[:, :qt, :2].detach().double() - prev[..., :2]) / dt
        prev_v = torch.einsum("bij,bqj->bqi", T_new_old[:, :2, :2], state.velocity.double())
        # a track born last frame has one box before this one: its velocity so far was regressed
        first = ~state.memory_valid[..., -2] if state.memory_valid.shape[-1] >= 2 else torch.ones_like(state.valid)
        v = torch.where(first.unsqueeze(-1), moved, w * moved + (1 - w) * prev_v)
        v = torch.where(state.valid.unsqueeze(-1), v, velocity[:, :qt].double())
        return torch.cat([v.to(velocity.dtype), velocity[:, qt:]], dim=1)

def build_tracker(cfg: TrackerConfig, hidden_dim: int, num_heads: int) -> QueryTracker:
    """The query tracker at the head's width."""
    return QueryTracker(cfg, hidden_dim, num_heads)


@dataclass
class TrackAssignment:
    """Ground-truth assignment of one frame's Q queries (made by the criterion, used for carrying).

    Attributes:
        matched: (B, Q) bool, the query is supervised as ground-truth agent ``target_index``.
        target_index: (B, Q) int64 index into the frame's M agents (read only where matched).
        instance: (B, Q) int64 instance id the query holds after this frame (where matched).
        freed: (B, Q) bool, a track query whose agent disappeared: supervised as empty, dropped.
        newborn: (B, Q) bool, a detection query Hungarian-matched to a newly appeared agent.
    """

    matched: torch.Tensor
    target_index: torch.Tensor
    instance: torch.Tensor
    freed: torch.Tensor
    newborn: torch.Tensor
