"""Online, streaming ViP3D: one frame at a time, state carried only in the track queries.

    model, cfg = load_checkpoint(path)
    stream = StreamingInference(model, cfg)
    stream.reset()                      # at the start of every scene
    pred = stream.step(frame)           # FrameBatch with B = 1 -> FramePrediction

Which queries become, stay and are reported as tracks is decided by the track rules
(vip3d/model/track_rules.py, ``cfg.model.track_rules``), applied here in their order.
A frame whose scene name differs from the previous frame's starts a new scene (the state is
reset), so forgetting ``reset`` cannot leak tracks across scenes.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from vip3d.checkpoint import load_checkpoint
from vip3d.config import BirthPass, ViP3DConfig
from vip3d.data.batch import FrameBatch
from vip3d.model import ViP3D, track_rules
from vip3d.model.boxes import decode_boxes
from vip3d.model.tracker import TrackState
from vip3d.model.vip3d import with_newborns

__all__ = ["FramePrediction", "StreamingInference", "load_checkpoint"]


@dataclass
class FramePrediction:
    """The N agents reported for one frame (ego frame of that frame).

    Attributes:
        boxes: (N, 9) [x, y, z, w, l, h, yaw, vx, vy] [m, rad, m/s].
        scores: (N,) detection score in [0, 1].
        labels: (N,) int64 class (0 vehicle, 1 pedestrian).
        track_ids: (N,) int64, stable across the frames of a scene.
        trajectories: (N, K, T, 2) future centres [m, ego frame].
        traj_scores: (N, K) mode probabilities (softmax, sum to 1).
        query_features: (N, C) the reported agents' query features (the "agent queries" that
            the Table 2 ablation feeds to a separate predictor).
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor
    track_ids: torch.Tensor
    trajectories: torch.Tensor
    traj_scores: torch.Tensor
    query_features: torch.Tensor

    def __len__(self) -> int:
        return int(self.scores.shape[0])


class StreamingInference:
    """Runs a trained model frame by frame over a scene (B = 1)."""

    def __init__(self, model: ViP3D, cfg: ViP3DConfig):
        self.model = model.eval()
        self.cfg = cfg
        self.device = next(model.parameters()).device
        self.state: TrackState | None = None
        self.scene: str | None = None
        self.reset()

    def reset(self) -> None:
        """Forget all tracks (call at the start of each scene)."""
        self.state = self.model.tracker.initial_state(1, self.device)
        self.scene = None

    @torch.no_grad()
    def step(self, frame: FrameBatch) -> FramePrediction:
        """Detect, track and predict on the next frame of the current scene."""
        if frame.batch_size != 1:
            raise ValueError(f"StreamingInference.step takes one frame (B = 1), got B = {frame.batch_size}")
        if self.scene is not None and frame.scene_name[0] != self.scene:
            self.reset()
        self.scene = frame.scene_name[0]
        frame = frame.to(self.device)
        state, tracker, rules = self.state, self.model.tracker, self.model.cfg.track_rules
        enc = self.model.encode(frame)
        out = self.model.decode(frame, state, enc)  # the track queries snapped (track_rules.snap) inside
        if rules.birth_pass is BirthPass.SEPARATE and state.num_slots:
            out = with_newborns(out, self.model.decode(frame, tracker.initial_state(1, self.device), enc))
        codes, labels = out.codes[-1], out.logits[-1].argmax(dim=-1)
        keep, track_id, misses, reported, next_id = track_rules.keep(
            rules, state, track_rules.rule_scores(rules, out), out.valid, centres=codes[..., :2], labels=labels,
            snapped=out.snapped)
        no_gt = torch.zeros_like(track_id)
        self.state = tracker.carry(state, out.query, codes[..., :3], codes[..., 8:10], keep, track_id, misses,
                                   no_gt, torch.zeros_like(keep), frame.T_global_ego, frame.timestamp_s, next_id,
                                   labels=labels)
        boxes = decode_boxes(codes)
        boxes[..., 7:9] = track_rules.reported_velocity(rules, state, codes[..., :3], boxes[..., 7:9],
                                                        frame.T_global_ego, frame.timestamp_s)
        sel = torch.nonzero(reported[0]).squeeze(1)
        trajectories, mode_logits = self.model.trajectories(out, torch.zeros_like(sel), sel)
        return FramePrediction(
            boxes=boxes[0, sel], scores=out.detection_scores[0, sel], labels=labels[0, sel],
            track_ids=track_id[0, sel], trajectories=trajectories, traj_scores=mode_logits.softmax(-1),
            query_features=out.query[0, sel])
