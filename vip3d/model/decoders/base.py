"""The trajectory-decoder interface every decoder (regression, goal-based, heatmap) implements.

A decoder maps agent queries (after agent-map attention) to K future trajectories in the ego frame
plus mode logits, and owns its loss. The criterion only calls ``loss`` on the matched queries and
sums the returned terms under the ``traj`` weight, so a new decoder needs nothing changed elsewhere
besides a DecoderKind member and one line in ``build_decoder``.

Coordinates: decoders predict in the agent's own frame (allocentric: origin at the detected centre,
x along the detected yaw) or as offsets in the ego frame (egocentric); ``to_ego`` / ``to_agent``
convert, so every decoder returns ego-frame trajectories.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass

import torch
from torch import nn

from vip3d.config import PredictionFrame


@dataclass
class AgentContext:
    """What a decoder sees for Q agent queries of B frames.

    Attributes:
        features: (B, Q, C) agent features (prediction width).
        centre_xy: (B, Q, 2) detected centre [m, ego frame].
        yaw: (B, Q) detected yaw [rad, ego frame].
        map_features: (B, P, C) polyline features (VectorNet, incl. the no-map token); with the
            agent-frame map (MapConfig.frame AGENT) P = 0 until ``ViP3D.agent_context`` encodes each
            decoded agent's own polylines.
        map_valid: (B, P) bool.
        map_polylines: (B, P', S, F) raw map vectors [m, ego frame] (goal candidates for TNT-like decoders).
        map_vector_valid: (B, P', S) bool.
    """

    features: torch.Tensor
    centre_xy: torch.Tensor
    yaw: torch.Tensor
    map_features: torch.Tensor
    map_valid: torch.Tensor
    map_polylines: torch.Tensor
    map_vector_valid: torch.Tensor

    def select(self, batch_index: torch.Tensor, query_index: torch.Tensor) -> AgentContext:
        """The A agents (batch_index[i], query_index[i]) as A frames of one query each, each with its
        frame's map: what a decoder needs to predict only those (every decoder treats queries
        independently, so their trajectories are the ones it would give them among all Q)."""
        bi, qi = batch_index, query_index
        return AgentContext(self.features[bi, qi][:, None], self.centre_xy[bi, qi][:, None], self.yaw[bi, qi][:, None],
                            self.map_features[bi], self.map_valid[bi], self.map_polylines[bi],
                            self.map_vector_valid[bi])


@dataclass
class TrajectoryOutput:
    """K trajectories per query; decoders may subclass to carry what their loss needs.

    Attributes:
        trajectories: (B, Q, K, T, 2) future centres [m, ego frame].
        mode_logits: (B, Q, K) unnormalised mode scores (softmax over K).
        local: (B, Q, K, T, 2) the same trajectories in the decoder's prediction frame.
    """

    trajectories: torch.Tensor
    mode_logits: torch.Tensor
    local: torch.Tensor


@dataclass
class TrajectoryTarget:
    """Ground truth of the A matched queries (flattened over the batch).

    Attributes:
        batch_index: (A,) int64 and query_index (A,) int64: which query of the output.
        future: (A, T, 2) future centres [m, ego frame]; future_valid (A, T) bool.
        centre_xy: (A, 2) and yaw (A,): the frame the matched queries predicted in (detected pose).
    """

    batch_index: torch.Tensor
    query_index: torch.Tensor
    future: torch.Tensor
    future_valid: torch.Tensor
    centre_xy: torch.Tensor
    yaw: torch.Tensor


def rotation(yaw: torch.Tensor) -> torch.Tensor:
    """(...,) yaw -> (..., 2, 2) rotation from the agent frame to the ego frame."""
    c, s = yaw.cos(), yaw.sin()
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def to_ego(local: torch.Tensor, centre_xy: torch.Tensor, yaw: torch.Tensor, frame: PredictionFrame) -> torch.Tensor:
    """(..., K, T, 2) points in the prediction frame of agents at (..., 2), (...,) -> ego frame [m]."""
    if frame is PredictionFrame.ALLOCENTRIC:
        local = torch.einsum("...ij,...ktj->...kti", rotation(yaw), local)
    return local + centre_xy[..., None, None, :]


def to_agent(points: torch.Tensor, centre_xy: torch.Tensor, yaw: torch.Tensor, frame: PredictionFrame) -> torch.Tensor:
    """(..., T, 2) ego-frame points -> the prediction frame of agents at (..., 2), (...,)."""
    rel = points - centre_xy[..., None, :]
    if frame is PredictionFrame.ALLOCENTRIC:
        rel = torch.einsum("...ji,...tj->...ti", rotation(yaw), rel)  # R^T rel
    return rel


class TrajectoryDecoder(nn.Module, abc.ABC):
    """Base class: ``forward(AgentContext) -> TrajectoryOutput`` and ``loss(output, target) -> terms``."""

    num_modes: int
    future_steps: int

    @abc.abstractmethod
    def forward(self, ctx: AgentContext) -> TrajectoryOutput:
        """Trajectories (B, Q, K, T, 2) [m, ego] and mode logits (B, Q, K) for every query."""

    @abc.abstractmethod
    def loss(self, out: TrajectoryOutput, target: TrajectoryTarget) -> dict[str, torch.Tensor]:
        """Named scalar loss terms on the matched queries (averaged over them; 0-d tensors)."""
