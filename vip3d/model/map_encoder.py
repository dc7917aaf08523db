"""VectorNet map encoder (Gao et al., 2020) and the agent-map cross attention of ViP3D.

Subgraph (per polyline p, vectors v_1..v_S with F features each), layer by layer:

    h_i  = MLP(v_i);   g = maxpool_i h_i;   v_i <- [h_i, g]           (masked over padded vectors)
    polyline feature = maxpool_i v_i

Global graph: self-attention among the polylines of a frame. A learned "no map" token is appended to
every frame, so that a frame without lanes still gives the agents something valid to attend to
(attention over an all-padded key set is NaN).

Agent-map attention (paper Sec. 3.2.1): Q' = LN(Q + Attn(Q + PosEnc(agent pose), M, M)).

Map frame (``MapConfig.frame``): EGO encodes the frame's polylines once, in the ego frame, and each
agent's query carries its pose; AGENT encodes, for each agent, its nearest polylines in its own frame
(``agent_frame_polylines``: origin at its centre, x along its yaw; the paper's allocentric view,
as the traditional pipeline's predictor reads the map), so that what an agent sees of the road does not
depend on where the ego is, and the pose encoding is the same constant for every agent.
"""
from __future__ import annotations

import torch
from torch import nn

from vip3d.config import MapConfig, PredictionFrame
from vip3d.data.maps import MAP_FEATURES
from vip3d.model.decoders.base import to_agent

#: coordinates are divided by this before entering MLPs [m] (keeps activations O(1)).
POSITION_SCALE_M = 50.0
#: self-attention layers among the polylines (VectorNet's global graph)
GLOBAL_LAYERS = 1
#: vector features that are positions [m] and the grouping id (an index, not a magnitude: zeroed).
_POSITION_FEATURES = [MAP_FEATURES.index(n) for n in ("x_start", "y_start", "x_end", "y_end")]
_ID_FEATURE = MAP_FEATURES.index("polyline_id")


class SubgraphLayer(nn.Module):
    """One VectorNet subgraph layer: per-vector MLP, max-pool over the polyline, concatenate."""

    def __init__(self, in_dim: int, hidden_dim: int):
        super().__init__()
        half = hidden_dim // 2
        self.mlp = nn.Sequential(nn.Linear(in_dim, half), nn.LayerNorm(half), nn.ReLU())

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, P, S, D) vectors, (B, P, S) valid -> (B, P, S, hidden_dim)."""
        h = self.mlp(x)
        pooled = h.masked_fill(~valid.unsqueeze(-1), float("-inf")).amax(dim=2, keepdim=True)
        pooled = torch.nan_to_num(pooled, neginf=0.0)  # empty polylines: zeros, never read
        return torch.cat([h, pooled.expand_as(h)], dim=-1)


class VectorNetEncoder(nn.Module):
    """Polyline subgraphs + global self-attention -> one feature per polyline (+ the no-map token)."""

    def __init__(self, cfg: MapConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.hidden_dim
        dims = [len(MAP_FEATURES)] + [c] * cfg.subgraph_layers
        self.subgraph = nn.ModuleList(SubgraphLayer(dims[i], c) for i in range(cfg.subgraph_layers))
        self.global_graph = nn.ModuleList(
            nn.TransformerEncoderLayer(c, cfg.num_heads, dim_feedforward=2 * c, dropout=0.0, batch_first=True)
            for _ in range(GLOBAL_LAYERS))
        self.no_map_token = nn.Parameter(torch.zeros(1, 1, c))

    def forward(self, polylines: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, P, S, F) vectors + (B, P, S) valid -> features (B, P + 1, C), valid (B, P + 1).

        Features follow vip3d/data/maps.py (MAP_FEATURES); positions are scaled by 1/50 here and
        the polyline id is dropped (the P axis already groups vectors). The last token is the
        learned no-map token.
        """
        b, p, s, f = polylines.shape
        if f != len(MAP_FEATURES):
            raise ValueError(f"map vectors have {f} features, not len(MAP_FEATURES) = {len(MAP_FEATURES)}")
        x = polylines.clone()
        x[..., _POSITION_FEATURES] = x[..., _POSITION_FEATURES] / POSITION_SCALE_M
        x[..., _ID_FEATURE] = 0.0
        for layer in self.subgraph:
            x = layer(x, valid)
        feat = x.masked_fill(~valid.unsqueeze(-1), float("-inf")).amax(dim=2)
        feat = torch.nan_to_num(feat, neginf=0.0)  # (B, P, C)
        poly_valid = valid.any(dim=2)
        feat = torch.cat([feat, self.no_map_token.expand(b, 1, -1)], dim=1)
        poly_valid = torch.cat([poly_valid, poly_valid.new_ones(b, 1)], dim=1)
        for layer in self.global_graph:
            feat = layer(feat, src_key_padding_mask=~poly_valid)
        return feat, poly_valid


class AgentMapAttention(nn.Module):
    """Agent queries attend to map polylines, with the agent's pose encoded into the query."""

    def __init__(self, hidden_dim: int, num_heads: int):
        super().__init__()
        self.pose_enc = nn.Sequential(nn.Linear(4, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, hidden_dim))
        self.attn = nn.MultiheadAttention(hidden_dim, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(hidden_dim)

    def forward(self, agents: torch.Tensor, centre_xy: torch.Tensor, yaw: torch.Tensor,
                map_feat: torch.Tensor, map_valid: torch.Tensor) -> torch.Tensor:
        """(B, Q, C) agents at (B, Q, 2) [m] / (B, Q) [rad]; map (B, P, C), (B, P) -> (B, Q, C)."""
        pose = torch.cat([centre_xy / POSITION_SCALE_M, yaw.sin().unsqueeze(-1), yaw.cos().unsqueeze(-1)], dim=-1)
        q = agents + self.pose_enc(pose)
        out, _ = self.attn(q, map_feat, map_feat, key_padding_mask=~map_valid, need_weights=False)
        return self.norm(agents + out)


def agent_frame_polylines(polylines: torch.Tensor, valid: torch.Tensor, centre_xy: torch.Tensor, yaw: torch.Tensor,
                          k: int, radius_m: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` polylines nearest to each of A agents, in the agent's frame.

    ``polylines`` (A, P, S, F) and ``valid`` (A, P, S) are each agent's frame's vectors [m, ego]
    (MAP_FEATURES), the agent at ``centre_xy`` (A, 2) [m, ego] with ``yaw`` (A,) [rad, ego]. A polyline's
    distance is that of its nearest valid vector end point; those farther than ``radius_m`` are left
    out. Returns (A, k, S, F) nearest first, positions p -> R(-yaw) (p - centre), the polyline id the
    index in the result, and (A, k, S) valid (all False for a slot with no polyline)."""
    a, p, s, f = polylines.shape
    k_all = min(k, p)
    # every vector's start and end point in the agent's frame (a rigid move: distances are kept)
    local = to_agent(polylines[..., :4].reshape(a, p * s * 2, 2), centre_xy, yaw, PredictionFrame.ALLOCENTRIC)
    local = local.reshape(a, p, s, 4)
    dist = local.reshape(a, p, s, 2, 2).norm(dim=-1).amin(dim=-1).masked_fill(~valid, float("inf")).amin(dim=-1)
    near_d, near = dist.topk(k_all, dim=1, largest=False)  # (A, k), nearest first
    picked = torch.cat([local, polylines[..., 4:]], dim=-1).gather(1, near[:, :, None, None].expand(-1, -1, s, f))
    picked_valid = valid.gather(1, near[:, :, None].expand(-1, -1, s)) & (near_d <= radius_m)[..., None]
    picked[..., _ID_FEATURE] = torch.arange(k_all, dtype=picked.dtype, device=picked.device)[None, :, None]
    picked = picked * picked_valid[..., None]
    if k_all < k:  # fewer polylines in the frame than asked: padded slots
        picked = torch.cat([picked, picked.new_zeros(a, k - k_all, s, f)], dim=1)
        picked_valid = torch.cat([picked_valid, picked_valid.new_zeros(a, k - k_all, s)], dim=1)
    return picked, picked_valid


def build_map_encoder(cfg: MapConfig) -> VectorNetEncoder:
    """The VectorNet encoder of ``cfg``."""
    return VectorNetEncoder(cfg)
