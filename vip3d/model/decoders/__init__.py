"""Trajectory decoders behind one interface (base.TrajectoryDecoder); ``build_decoder`` picks one."""
from __future__ import annotations

from vip3d.config import DecoderKind, PredictionConfig
from vip3d.errors import UserError
from vip3d.model.decoders.base import AgentContext, TrajectoryDecoder, TrajectoryOutput, TrajectoryTarget
from vip3d.model.decoders.goal import GoalDecoder
from vip3d.model.decoders.heatmap import HeatmapDecoder
from vip3d.model.decoders.regression import RegressionDecoder

__all__ = ["AgentContext", "TrajectoryDecoder", "TrajectoryOutput", "TrajectoryTarget", "RegressionDecoder", "build_decoder"]


def build_decoder(cfg: PredictionConfig) -> TrajectoryDecoder:
    """The decoder ``cfg.decoder`` names (add a branch here for a new DecoderKind)."""
    if cfg.decoder is DecoderKind.REGRESSION:
        return RegressionDecoder(cfg)
    if cfg.decoder is DecoderKind.GOAL:
        return GoalDecoder(cfg)
    if cfg.decoder is DecoderKind.HEATMAP:
        return HeatmapDecoder(cfg)
    raise UserError(f"trajectory decoder '{cfg.decoder.value}' is not available; use 'regression'")
