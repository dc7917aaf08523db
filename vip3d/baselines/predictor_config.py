"""The trajectory-only predictor's sizes and training (without torch: `vip3d experiments --help` reads them)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PredictorConfig:
    """Sizes of the trajectory-only predictor.

    Attributes:
        past_steps: Tp. future_steps: T. num_modes: K. hidden_dim: width.
        map_polylines: P, nearest pieces per agent. map_radius_m: pieces farther are dropped [m].
        map_features: F of a map vector. query_dim: C of agent queries (0: no query input).
        decoder: "regression" (an MLP, min-of-K), "goal" (TNT) or "heatmap" (HOME): the last two are
            the model's decoders (vip3d/model/decoders/) run in the predictor's frame.
        frame: "allocentric" (x along the agent's heading) or "egocentric" (axes of the ego vehicle,
            origin still at the agent), the paper's Table 4 switch.
        cue_frames: k, an agent's cue input is its cue-attribute class probabilities averaged over its
            last k keyframes (vip3d.data.cues.mean_cues; 0: no cue input).
    """

    past_steps: int = 4
    future_steps: int = 12
    num_modes: int = 6
    hidden_dim: int = 64
    map_polylines: int = 16
    map_radius_m: float = 30.0
    map_features: int = 8
    query_dim: int = 0
    decoder: str = "regression"
    frame: str = "allocentric"
    cue_frames: int = 0

    def __post_init__(self):
        if self.decoder not in ("regression", "goal", "heatmap"):
            raise ValueError(f"PredictorConfig.decoder must be regression, goal or heatmap, got {self.decoder!r}")
        if self.frame not in ("allocentric", "egocentric"):
            raise ValueError(f"PredictorConfig.frame must be allocentric or egocentric, got {self.frame!r}")
        if self.cue_frames < 0:
            raise ValueError(f"PredictorConfig.cue_frames must be >= 0, got {self.cue_frames}")


@dataclass(frozen=True)
class PredictorTrainConfig:
    """Training of the predictor: AdamW, cosine decay, batches of agents."""

    steps: int = 2000
    batch_size: int = 128
    lr: float = 2e-3
    weight_decay: float = 1e-4
    max_minutes: float | None = None
