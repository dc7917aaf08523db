"""ViP3D: the parts composed into one model that runs a clip frame by frame (paper Fig. 2).

Per frame t:
    image features  = FPN(ResNet(6 images))
    queries         = [track queries carried from t-1 (propagated; with track_rules.snap_radius_m their
                       reference points snapped to the image head's proposals), newborn detection queries]
    head            = DETR3D decoder over the queries -> class logits, boxes, agent queries
    prediction      = decoder(AgentMapAttention(Linear(agent queries), VectorNet(map)))
                      (MapConfig.frame AGENT: VectorNet of each decoded agent's own polylines in its
                      frame, at decode time: ``agent_context``)
    carry           = the tracker keeps the queries that hold an agent (training: the criterion's
                      assignment; inference: the track rules of model/track_rules.py) with a memory-bank update

The tracker state is the only thing carried between frames: there is no other memory.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
from torch import nn

from vip3d.config import FrameHeading, MapFrame, ModelConfig
from vip3d.data.batch import ClipBatch, FrameBatch
from vip3d.model.backbone import ResNet, build_backbone
from vip3d.model.boxes import code_yaw
from vip3d.model.decoders import TrajectoryDecoder, build_decoder
from vip3d.model.decoders.base import AgentContext
from vip3d.model.detr3d_head import DETR3DHead, build_head, grid_reference_points
from vip3d.model.fpn import FPN, build_fpn
from vip3d.model.image_aux import ImageAuxHead, ImageAuxOutput, camera_rays, heatmap_proposals
from vip3d.model.map_encoder import AgentMapAttention, VectorNetEncoder, agent_frame_polylines, build_map_encoder
from vip3d.model.precision import conv_layout, image_autocast
from vip3d.model.track_rules import motion_yaw, snap
from vip3d.model.tracker import QueryTracker, TrackAssignment, TrackState, build_tracker


@dataclass
class FrameOutput:
    """Everything the model predicts for one frame of B streams, Q = Qt track + Qd newborn queries.

    Attributes:
        logits: (L, B, Q, num_classes) per decoder layer.
        codes: (L, B, Q, 10) box codes per decoder layer (see model/boxes.py).
        query: (B, Q, C) agent queries (last decoder layer).
        valid: (B, Q) bool, False for padded track slots.
        num_track_slots: Qt; queries [:Qt] are track queries, [Qt:] newborn detection queries.
        agents: what the trajectory decoder reads for every query (features after the map attention,
            the pose it predicts from, the map). The decoder is not run here: training runs it on the
            matched queries only (the criterion), inference on the reported tracks
            (``ViP3D.trajectories``), since the goal and heatmap decoders cost most of a frame on all Q.
            None when decoded without prediction (the perception stage).
        image: the image auxiliary head's centre heatmaps, depth and offsets (model/image_aux.py);
            None without it.
        quality: (L, B, Q) localisation-quality logits per decoder layer (``HeadConfig.quality_branch``);
            None without the branch.
        snapped: (B, Qt) bool, the track queries whose reference point snapped to a proposal
            (``TrackRulesConfig.snap_radius_m``); None without heatmap proposals.
        cues: (B, Q, NUM_CUE_LOGITS) cue-attribute logits (``HeadConfig.cue_head``), else None.
    """

    logits: torch.Tensor
    codes: torch.Tensor
    query: torch.Tensor
    valid: torch.Tensor
    num_track_slots: int
    agents: AgentContext | None
    image: ImageAuxOutput | None = None
    quality: torch.Tensor | None = None
    snapped: torch.Tensor | None = None
    cues: torch.Tensor | None = None

    @property
    def agent_centre(self) -> torch.Tensor:
        """(B, Q, 2) the centre the decoder predicts from [m, ego]."""
        return self.agents.centre_xy

    @property
    def agent_yaw(self) -> torch.Tensor:
        """(B, Q) the yaw the decoder predicts in [rad, ego]."""
        return self.agents.yaw

    @property
    def scores(self) -> torch.Tensor:
        """(B, Q) class score: the highest class probability of the last layer (the tracker's rules use it)."""
        return self.logits[-1].sigmoid().amax(dim=-1)

    @property
    def detection_scores(self) -> torch.Tensor:
        """(B, Q) score of a reported box: sqrt(class score x predicted quality) with a quality
        branch (a box likely far from its agent ranks lower), the class score without."""
        if self.quality is None:
            return self.scores
        return (self.scores * self.quality[-1].sigmoid()).sqrt()


@dataclass
class FrameEncoding:
    """One frame's images encoded for the decoder (``ViP3D.encode``).

    Attributes:
        features: FPN levels, each (B, N, C, h, w).
        image_hw: (H, W) of the input images [px].
        det_query: (B, Qd, C) and det_ref (B, Qd, 3) [m]: the detection queries (learned, then the
            heatmap proposals') and their reference points.
        image: the image auxiliary head's output; None without it.
        proposals: heatmap proposals (reference points (B, P, 3), content (B, P, C), peaks (B, P),
            classes (B, P)); None without them.
    """

    features: list[torch.Tensor]
    image_hw: tuple[int, int]
    det_query: torch.Tensor
    det_ref: torch.Tensor
    image: ImageAuxOutput | None = None
    proposals: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None


def with_newborns(out: FrameOutput, alone: FrameOutput) -> FrameOutput:
    """``out``'s track queries followed by the detection queries of ``alone``, the same frame
    decoded without tracks (``TrackRulesConfig.birth_pass`` SEPARATE): what the tracker's rules
    then read. The image head's output and the snapping are ``out``'s."""
    if alone.num_track_slots:
        raise ValueError("with_newborns: the separate pass must be decoded without track queries")
    qt = out.num_track_slots

    def join(a: torch.Tensor, b: torch.Tensor, dim: int) -> torch.Tensor:
        return torch.cat([a.narrow(dim, 0, qt), b], dim=dim)

    agents = None
    if out.agents is not None:
        agents = replace(out.agents, features=join(out.agents.features, alone.agents.features, 1),
                         centre_xy=join(out.agents.centre_xy, alone.agents.centre_xy, 1),
                         yaw=join(out.agents.yaw, alone.agents.yaw, 1))  # the map is the same frame's
    return FrameOutput(
        join(out.logits, alone.logits, 2), join(out.codes, alone.codes, 2), join(out.query, alone.query, 1),
        join(out.valid, alone.valid, 1), qt, agents, out.image,
        None if out.quality is None else join(out.quality, alone.quality, 2), out.snapped,
        None if out.cues is None else join(out.cues, alone.cues, 1))


#: assigner(frame output, frame, state before the frame) -> assignment (the criterion provides it).
Assigner = Callable[[FrameOutput, FrameBatch, TrackState], TrackAssignment]


class ViP3D(nn.Module):
    """Backbone + FPN + DETR3D head + query tracker + map encoder + trajectory decoder."""

    def __init__(self, cfg: ModelConfig, backbone: ResNet, fpn: FPN, head: DETR3DHead, tracker: QueryTracker,
                 map_encoder: VectorNetEncoder | None, agent_map: AgentMapAttention | None, decoder: TrajectoryDecoder):
        super().__init__()
        self.cfg = cfg
        self.backbone, self.fpn, self.head, self.tracker = backbone, fpn, head, tracker
        self.map_encoder, self.agent_map, self.decoder = map_encoder, agent_map, decoder
        c, cp = cfg.head.hidden_dim, cfg.prediction.hidden_dim
        self.det_query = nn.Parameter(torch.randn(cfg.head.num_queries, c))  # newborn query content (N(0, 1), like nn.Embedding)
        det_ref = grid_reference_points(cfg.head.num_queries, cfg.head)
        self.register_buffer("det_ref_norm", det_ref)  # (Qd, 3) in [0, 1] over PC_RANGE
        self.agent_proj = nn.Sequential(nn.Linear(c, cp), nn.LayerNorm(cp), nn.ReLU())
        # a frame without map input still needs a valid key for the agents (see map_encoder.py)
        self.no_map = nn.Parameter(torch.zeros(1, 1, cp)) if map_encoder is None else None
        self.image_aux = ImageAuxHead(c, cfg.head.num_classes, lamp_target=cfg.head.lamp_target) if cfg.head.image_aux else None
        if cfg.head.num_proposals:
            # content of a proposal query: a learned embedding plus the FPN feature at its peak
            self.proposal_query = nn.Parameter(torch.randn(1, 1, c))
            self.proposal_proj = nn.Linear(c, c)
        self.motion_embed = None
        if cfg.prediction.motion_input_frames:
            f = cfg.prediction.motion_input_frames
            with torch.random.fork_rng(devices=[]):  # the rest of the run draws what it would without it
                self.motion_embed = nn.Sequential(nn.Linear(3 * f, cp), nn.ReLU(), nn.Linear(cp, cp))
            nn.init.zeros_(self.motion_embed[2].weight)  # adds nothing until trained
            nn.init.zeros_(self.motion_embed[2].bias)
        # images (B, N, 3, H, W) -> FPN levels in place of ``image_features``: a frozen backbone's
        # feature cache (vip3d/feature_cache.py; ``use_feature_source``); None computes them
        self.feature_source: Callable[[torch.Tensor], list[torch.Tensor]] | None = None
        # The image convolutions' weights and activations in the layout that is faster for the mode
        # (precision.conv_layout; ``train`` switches it): channels-last (NHWC, oneDNN's own) made streaming
        # ~1.2-1.3x faster on a 2-core AVX2 CPU; the same numbers to float rounding either way.
        self.image_layout: torch.memory_format | None = None  # the backbone's input layout
        self._layouts: tuple[torch.memory_format, torch.memory_format] | None = None  # (trunk, image head)
        self._set_image_layout()

    def train(self, mode: bool = True) -> ViP3D:
        """``nn.Module.train``, with the image convolutions' layout for the mode."""
        super().train(mode)
        self._set_image_layout()
        return self

    def use_feature_source(self, source: Callable[[torch.Tensor], list[torch.Tensor]]) -> None:
        """Read the FPN levels from ``source`` (a frozen backbone + FPN's) instead of computing them."""
        self.feature_source = source
        self._set_image_layout()

    def _set_image_layout(self) -> None:
        device = self.det_query.device
        layout = conv_layout(self.training, device)
        # a frozen backbone + FPN (a feature source's) only runs forward: the forward's layout in
        # every mode (its forward 0.73x of NCHW's in float32 on a 2-core AVX2 CPU, a frozen step ~0.95x)
        trunk = conv_layout(False, device) if self.feature_source is not None else layout
        if (trunk, layout) != self._layouts:
            for part, want in ((self.backbone, trunk), (self.fpn, trunk), (self.image_aux, layout)):
                if part is not None:
                    part.to(memory_format=want)
            self.image_layout, self._layouts = trunk, (trunk, layout)

    def image_features(self, images: torch.Tensor) -> list[torch.Tensor]:
        """(B, N, 3, H, W) -> FPN levels, each (B, N, C, h, w)."""
        b, n = images.shape[:2]
        with image_autocast(self.cfg.image_precision, images.device):
            levels = self.fpn(self.backbone(images.flatten(0, 1).contiguous(memory_format=self.image_layout)))
        return [f.float().reshape(b, n, *f.shape[1:]) for f in levels]

    def forward_frame(self, frame: FrameBatch, state: TrackState, predict: bool = True) -> FrameOutput:
        """Detect, track and predict (unless not ``predict``) on one frame given the tracks carried
        from the previous one."""
        return self.decode(frame, state, self.encode(frame), predict)

    def encode(self, frame: FrameBatch) -> FrameEncoding:
        """What a frame's queries decode from: image features, the image head, its proposals."""
        b = frame.batch_size
        source = self.image_features if self.feature_source is None else self.feature_source
        features = source(frame.images)
        image_hw = tuple(frame.images.shape[-2:])
        det_ref = self.head.denormalise(self.det_ref_norm).expand(b, -1, -1)
        det_query = self.det_query.expand(b, -1, -1)
        image, proposals = None, None
        if self.image_aux is not None:
            rays = camera_rays(frame.ego_to_image, image_hw, tuple(features[0].shape[-2:]))
            with image_autocast(self.cfg.image_precision, frame.images.device):
                image = self.image_aux(features[0], rays)
        if self.cfg.head.num_proposals:
            proposals = self.proposals(features[0], image, frame.ego_to_image, image_hw)
            det_ref, det_query = torch.cat([det_ref, proposals[0]], 1), torch.cat([det_query, proposals[1]], 1)
        return FrameEncoding(features, image_hw, det_query, det_ref, image, proposals)

    def decode(self, frame: FrameBatch, state: TrackState, enc: FrameEncoding, predict: bool = True) -> FrameOutput:
        """The decoder, the tracker's propagation and the prediction over [track queries of
        ``state``, detection queries of ``enc``] (``encode`` of the same frame); without ``predict``
        the agents are not prepared for the trajectory decoder (no map encoding: a detector's pass)."""
        b = frame.batch_size
        features, image_hw, det_query, det_ref, image = enc.features, enc.image_hw, enc.det_query, enc.det_ref, enc.image
        track_ref = self.tracker.propagate(state, frame.T_global_ego, frame.timestamp_s)  # (B, Qt, 3)
        snapped = None
        if enc.proposals is not None:
            prop_ref, _, prop_peak, prop_label = enc.proposals
            track_ref, snapped = snap(self.cfg.track_rules, track_ref, state, prop_ref, prop_label, prop_peak)
        query = torch.cat([state.query, det_query], dim=1)
        ref = torch.cat([track_ref, det_ref], dim=1)
        valid = torch.cat([state.valid, state.valid.new_ones(b, det_ref.shape[1])], dim=1)
        head = self.head(query, ref, features, frame.ego_to_image, image_hw, ~valid)
        if not predict:
            return FrameOutput(head.logits, head.codes, head.query, valid, state.num_slots, None, image,
                               head.quality, snapped, head.cues)

        last = head.codes[-1]
        centre, yaw = last[..., :2], code_yaw(last)
        centre, yaw = centre.detach(), yaw.detach()  # the trajectory loss trains the features, not the boxes
        if self.cfg.prediction.frame_heading is FrameHeading.MOTION:  # the frame along a moved track's motion
            yaw = motion_yaw(state, centre, yaw, frame.T_global_ego, frame.timestamp_s)
        agents = self.agent_proj(head.query)
        if self.motion_embed is not None:
            offsets, known = self.tracker.past_offsets(state, centre, yaw, frame.T_global_ego,
                                                       self.cfg.prediction.motion_input_frames)
            scale = 10.0  # [m]: a vehicle moves ~4-8 m per 0.5 s frame, a pedestrian ~0.7
            agents = agents + self.motion_embed(torch.cat([offsets.flatten(2) / scale, known.to(offsets.dtype)], dim=-1))
        if self.agent_frame_map:  # the map is read per decoded agent (agent_context)
            map_feat, map_valid = agents.new_zeros(b, 0, agents.shape[-1]), valid.new_zeros(b, 0)
        else:
            if self.map_encoder is not None:
                map_feat, map_valid = self.map_encoder(frame.map_polylines, frame.map_valid)
            else:
                map_feat, map_valid = self.no_map.expand(b, 1, -1), valid.new_ones(b, 1)
            agents = self.agent_map(agents, centre, yaw, map_feat, map_valid)
        ctx = AgentContext(agents, centre, yaw, map_feat, map_valid, frame.map_polylines, frame.map_valid)
        return FrameOutput(head.logits, head.codes, head.query, valid, state.num_slots, ctx, image, head.quality,
                           snapped, head.cues)

    @property
    def agent_frame_map(self) -> bool:
        """Whether each decoded agent reads its own polylines in its frame (MapConfig.frame AGENT)."""
        return self.map_encoder is not None and self.cfg.map.frame is MapFrame.AGENT

    def agent_context(self, agents: AgentContext, batch_index: torch.Tensor, query_index: torch.Tensor) -> AgentContext:
        """What the decoder reads for A of a frame's queries (batch_index[i], query_index[i]), as A
        frames of one query (``AgentContext.select``). With the agent-frame map, each agent's
        ``MapConfig.agent_polylines`` nearest polylines are encoded here in its own frame and its
        feature attends to them (at the origin of that frame): only the decoded agents pay for it."""
        ctx = agents.select(batch_index, query_index)
        if not self.agent_frame_map or not len(batch_index):  # (no agents: attention cannot run on a batch of 0)
            return ctx
        m = self.cfg.map
        local, local_valid = agent_frame_polylines(ctx.map_polylines, ctx.map_vector_valid, ctx.centre_xy[:, 0],
                                                   ctx.yaw[:, 0], m.agent_polylines, m.agent_radius_m)
        map_feat, map_valid = self.map_encoder(local, local_valid)
        a = len(batch_index)
        features = self.agent_map(ctx.features, ctx.features.new_zeros(a, 1, 2), ctx.features.new_zeros(a, 1),
                                  map_feat, map_valid)
        return replace(ctx, features=features, map_features=map_feat, map_valid=map_valid)

    def trajectories(self, out: FrameOutput, batch_index: torch.Tensor,
                     query_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The decoder on A of a frame's queries (batch_index[i], query_index[i]): trajectories
        (A, K, T, 2) [m, ego] and their mode logits (A, K)."""
        traj = self.decoder(self.agent_context(out.agents, batch_index, query_index))
        return traj.trajectories[:, 0], traj.mode_logits[:, 0]

    def proposals(self, finest: torch.Tensor, image: ImageAuxOutput, ego_to_image: torch.Tensor,
                  image_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reference points (B, P, 3) [m], content (B, P, C), peak probabilities (B, P) and classes
        (B, P) of the heatmap-proposal queries."""
        points, peaks, index = heatmap_proposals(image, ego_to_image, image_hw, self.cfg.head.num_proposals)
        labels = image.heat.transpose(1, 2).flatten(2).argmax(dim=1).gather(1, index)  # (B, P)
        points = points.clamp(self.head.pc_min, self.head.pc_min + self.head.pc_size)  # beyond the range: on its border
        b, n, c = finest.shape[:3]
        cells = finest.permute(0, 1, 3, 4, 2).reshape(b, -1, c)  # (B, N*h*w, C)
        peak_feat = cells.gather(1, index.unsqueeze(-1).expand(-1, -1, c))
        return points, self.proposal_query + self.proposal_proj(peak_feat), peaks, labels

    def carry_training(self, state: TrackState, out: FrameOutput, frame: FrameBatch, assignment: TrackAssignment,
                       erase: float = 0.0) -> TrackState:
        """Next state in training: keep the queries that hold a ground-truth agent, each but with
        probability ``erase`` (MOTR's track query erasing, drawn from torch's global RNG)."""
        b, q = out.valid.shape
        zeros = torch.zeros(b, q, dtype=torch.long, device=out.valid.device)
        last = out.codes[-1]
        holders = assignment.matched & out.valid
        keep = holders
        if erase > 0:
            keep = keep & (torch.rand(b, q, device=keep.device) >= erase)
        return self.tracker.carry(
            state, out.query, last[..., :3], last[..., 8:10], keep=keep,
            track_id=zeros, misses=zeros, instance=assignment.instance, assigned=assignment.matched,
            T_global_ego=frame.T_global_ego, timestamp_s=frame.timestamp_s, next_id=state.next_id,
            labels=out.logits[-1].argmax(dim=-1))

    def forward_clip(self, clip: ClipBatch, assigner: Assigner, erase: float = 0.0,
                     predict: bool = True) -> list[tuple[FrameOutput, TrackAssignment]]:
        """Run a training clip frame by frame; the criterion's ``assigner`` decides what is carried.

        With ``erase`` > 0 each query that holds an agent is dropped before the next frame with that
        probability, so that frame supervises a detection query as the agent's newborn while other
        tracks are alive (TrainConfig.track_erase). Without ``predict`` the frames are only detected
        (the perception stage).
        """
        state = self.tracker.initial_state(clip.batch_size, clip.frames[0].images.device)
        results = []
        for t, frame in enumerate(clip.frames):
            out = self.forward_frame(frame, state, predict)
            assignment = assigner(out, frame, state)
            if t + 1 < len(clip.frames):
                state = self.carry_training(state, out, frame, assignment, erase)
            results.append((out, assignment))
        return results


def build_model(cfg: ModelConfig) -> ViP3D:
    """Wire the parts ``cfg`` describes into one ViP3D model."""
    backbone = build_backbone(cfg.backbone)
    fpn = build_fpn(backbone.out_channels, cfg.head.hidden_dim)
    head = build_head(cfg.head, num_levels=len(backbone.out_channels))
    tracker = build_tracker(cfg.tracker, cfg.head.hidden_dim, cfg.head.num_heads)
    map_encoder = build_map_encoder(cfg.map) if cfg.map.enabled else None
    agent_map = AgentMapAttention(cfg.prediction.hidden_dim, cfg.map.num_heads)
    decoder = build_decoder(cfg.prediction)
    return ViP3D(cfg, backbone, fpn, head, tracker, map_encoder, agent_map, decoder)
