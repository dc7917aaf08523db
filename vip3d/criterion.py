"""The ViP3D loss: tracklet-aware label assignment, then classification + box + trajectory terms.

Assignment at frame t (paper Sec. 3.1.2, MOTR):
  * a track query that held agent a at t-1 keeps a while a is annotated at t;
  * a track query whose agent disappeared is supervised as empty (background) and freed;
  * a track query that held no agent (a false-positive track inserted in training) is supervised
    as empty and dropped;
  * agents that appear at t (held by no track query) are Hungarian-matched to the newborn
    detection queries only.

Loss of a clip = sum over frames of the weighted terms (``weights``):
    cls       sigmoid focal loss over all real queries, normalised by the matched count
    box       weighted L1 on box codes of matched queries, normalised by the matched count
              (cls and box are averaged over the decoder layers when ``aux_layers``)

Auxiliary layers (DETR's deep supervision) keep the track queries' assignment but match the
newborn agents to the detection queries again with that layer's own outputs (``layer_assignment``),
as DETR and DETR3D do. Supervising every layer with the last layer's matching instead makes a
feedback loop: the last layer learns large constant offsets, matching then pairs queries with
agents far from their reference points, the first layer is pulled there too, and on the small
dataset every query collapsed to one image-independent offset (box loss rising 2 -> 10, AP 0).
    traj_*    the trajectory decoder's own terms on the matched queries with a future
    image_*   the image auxiliary head's centre-heatmap, depth and offset terms, and with
              ``HeadConfig.lamp_target`` its cue term at the lamps (image_lamp; model/image_aux.py),
              class-weighted as the cue term
    quality   binary cross-entropy of the quality branch on matched queries towards
              exp(-|centre_xy - agent_xy| / quality_scale_m), the distance taken without gradient
              (the branch learns to rate boxes, not to move them); averaged over layers like box
    cue       the cue head's cross-entropy per attribute (vip3d/data/cues.py) on the matched queries
              whose agent has that attribute, class-weighted (``cue_class_weights``: a lit indicator
              is rare), summed over the attributes
A frame decoded without prediction (the perception stage) has no trajectory terms.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from vip3d.config import LossConfig
from vip3d.data.batch import ClipBatch, FrameBatch
from vip3d.data.cues import CUE_ATTRIBUTES, cue_logit_slices
from vip3d.distributed import active, batch_div, batch_mean
from vip3d.matcher import HungarianMatcher, build_matcher
from vip3d.model.boxes import encode_boxes
from vip3d.model.decoders import TrajectoryDecoder, TrajectoryTarget
from vip3d.model.decoders.base import AgentContext
from vip3d.model.image_aux import heatmap_loss, heatmap_targets, lamp_cue_loss, lamp_cue_targets
from vip3d.model.tracker import TrackAssignment, TrackState
from vip3d.model.vip3d import FrameOutput, ViP3D

#: per box-code entry (x, y, z, log w, log l, log h, sin, cos, vx, vy): DETR3D's code weights
BOX_CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)
#: sigmoid focal loss parameters (RetinaNet's)
FOCAL_ALPHA, FOCAL_GAMMA = 0.25, 2.0
#: (a frame's agents, batch_index (A,), query_index (A,)) -> the decoder's input for those A queries
AgentContextFn = Callable[[AgentContext, torch.Tensor, torch.Tensor], AgentContext]
#: the Hungarian matcher's class and box cost weights
MATCH_CLS, MATCH_BOX = 2.0, 0.25
#: a matched query's quality target is exp(-d / this), d its centre's distance to its agent [m]
QUALITY_SCALE_M = 1.0


@dataclass
class ClipLoss:
    """Total loss of a clip and its weighted terms (summed over frames).

    Attributes:
        total: 0-d tensor with gradient.
        terms: name -> weighted value (floats, detached), e.g. {"cls": .., "box": .., "traj_reg": ..}.
        num_matched: matched queries summed over frames (how much supervision the clip gave).
    """

    total: torch.Tensor
    terms: dict[str, float]
    num_matched: int


class ViP3DCriterion:
    """Assignment + one method per loss term + an explicit weight table."""

    def __init__(self, cfg: LossConfig, matcher: HungarianMatcher, decoder: TrajectoryDecoder, num_classes: int,
                 cue_class_weights: list[torch.Tensor] | None = None,
                 agent_context: AgentContextFn = AgentContext.select):
        self.cfg = cfg
        self.matcher = matcher
        self.decoder = decoder
        # the decoder's input for the matched queries (ViP3D.agent_context: the agent-frame map is read there)
        self.agent_context = agent_context
        self.num_classes = num_classes
        self.box_weights = torch.tensor(BOX_CODE_WEIGHTS)
        # per cue attribute, (classes,) weights of its cross-entropy (None: all 1)
        self.cue_class_weights = cue_class_weights or [torch.ones(len(c)) for c in CUE_ATTRIBUTES.values()]

    def weight(self, term: str) -> float:
        """The weight table: cls, box, traj_mode, and every other decoder term under traj."""
        table = {"cls": self.cfg.cls, "box": self.cfg.box, "traj_mode": self.cfg.traj_mode,
                 "image_heat": self.cfg.image_heat, "image_depth": self.cfg.image_depth,
                 "image_offset": self.cfg.image_offset, "image_lamp": self.cfg.image_lamp,
                 "quality": self.cfg.quality, "cue": self.cfg.cue}
        return table.get(term, self.cfg.traj if term.startswith("traj_") else 0.0)

    @torch.no_grad()
    def assign(self, out: FrameOutput, frame: FrameBatch, state: TrackState) -> TrackAssignment:
        """Tracklet-aware assignment of this frame's queries (track slots first, then newborns)."""
        b, q = out.valid.shape
        qt, m = out.num_track_slots, frame.gt_valid.shape[1]
        dev = out.valid.device
        # (B, Qt, M): track query holds the instance of agent m, which is annotated now
        holds = (state.assigned & state.valid).unsqueeze(2) & frame.gt_valid.unsqueeze(1) \
            & (state.instance.unsqueeze(2) == frame.gt_instance.unsqueeze(1))
        kept = holds.any(dim=2)  # (B, Qt)
        matched = torch.zeros(b, q, dtype=torch.bool, device=dev)
        target = torch.zeros(b, q, dtype=torch.long, device=dev)
        matched[:, :qt] = kept
        if m:
            target[:, :qt] = holds.to(torch.int8).argmax(dim=2)
        freed = torch.zeros_like(matched)
        freed[:, :qt] = state.assigned & state.valid & ~kept
        newborn_gt = frame.gt_valid & ~holds.any(dim=1)  # (B, M)
        return self._match_newborns(out, frame, -1, matched, target, newborn_gt, freed)

    def _match_newborns(self, out: FrameOutput, frame: FrameBatch, layer: int, kept: torch.Tensor,
                        target: torch.Tensor, newborn_gt: torch.Tensor, freed: torch.Tensor) -> TrackAssignment:
        """The assignment of track queries ``kept`` (B, Q) holding agents ``target`` (B, Q), plus
        the agents ``newborn_gt`` (B, M) Hungarian-matched to detection queries with ``layer``'s outputs."""
        m, dev = frame.gt_valid.shape[1], kept.device
        detection = torch.zeros_like(kept)
        detection[:, out.num_track_slots:] = out.valid[:, out.num_track_slots:]
        pairs = self.matcher(out.logits[layer], out.codes[layer], frame.gt_labels, encode_boxes(frame.gt_boxes),
                             newborn_gt, detection)
        matched, target, newborn = kept.clone(), target.clone(), torch.zeros_like(kept)
        for i, (qi, mi) in enumerate(pairs):
            matched[i, qi.to(dev)] = True
            newborn[i, qi.to(dev)] = True
            target[i, qi.to(dev)] = mi.to(dev)
        instance = torch.gather(frame.gt_instance, 1, target.clamp_max(max(m - 1, 0))) if m else target
        return TrackAssignment(matched=matched, target_index=target, instance=instance, freed=freed, newborn=newborn)

    @torch.no_grad()
    def layer_assignment(self, out: FrameOutput, frame: FrameBatch, a: TrackAssignment, layer: int) -> TrackAssignment:
        """The assignment supervising decoder layer ``layer``: track queries as in ``a`` (their agents
        are fixed by the tracklets), newborn agents Hungarian-matched with this layer's outputs."""
        if layer in (-1, out.logits.shape[0] - 1):
            return a
        kept = a.matched & ~a.newborn  # track queries holding their agent
        held = torch.zeros_like(frame.gt_valid)
        bi, qi = torch.nonzero(kept, as_tuple=True)
        held[bi, a.target_index[bi, qi]] = True
        return self._match_newborns(out, frame, layer, kept, torch.where(kept, a.target_index, 0),
                                    frame.gt_valid & ~held, a.freed)

    def loss_cls(self, logits: torch.Tensor, out: FrameOutput, frame: FrameBatch, a: TrackAssignment) -> torch.Tensor:
        """Sigmoid focal loss of (B, Q, C) logits; matched queries target their agent's class."""
        labels = torch.gather(frame.gt_labels, 1, a.target_index) if frame.gt_labels.shape[1] else a.target_index
        target = F.one_hot(labels, self.num_classes).to(logits.dtype) * a.matched.unsqueeze(-1)
        p = logits.sigmoid()
        ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
        p_t = p * target + (1 - p) * (1 - target)
        alpha_t = FOCAL_ALPHA * target + (1 - FOCAL_ALPHA) * (1 - target)
        focal = alpha_t * (1 - p_t).pow(FOCAL_GAMMA) * ce
        return batch_div((focal * out.valid.unsqueeze(-1)).sum(), a.matched.sum(), min_count=1)

    def loss_box(self, codes: torch.Tensor, frame: FrameBatch, a: TrackAssignment) -> torch.Tensor:
        """Weighted L1 between (B, Q, 10) codes of matched queries and their agents' codes."""
        bi, qi = torch.nonzero(a.matched, as_tuple=True)
        if bi.numel() == 0 and not active():
            return codes.new_zeros(())
        gt = encode_boxes(frame.gt_boxes[bi, a.target_index[bi, qi]])
        l1 = (codes[bi, qi] - gt).abs() * self.box_weights.to(codes)
        return batch_div(l1.sum(), bi.numel())

    def loss_quality(self, quality: torch.Tensor, codes: torch.Tensor, frame: FrameBatch,
                     a: TrackAssignment) -> torch.Tensor:
        """BCE of (B, Q) quality logits of matched queries towards their boxes' ``quality_target``."""
        bi, qi = torch.nonzero(a.matched, as_tuple=True)
        if bi.numel() == 0 and not active():
            return quality.new_zeros(())
        gt_xy = frame.gt_boxes[bi, a.target_index[bi, qi], :2]
        target = quality_target(codes[bi, qi, :2].detach(), gt_xy, QUALITY_SCALE_M)
        if active():
            return batch_mean(F.binary_cross_entropy_with_logits(quality[bi, qi], target, reduction="none"))
        return F.binary_cross_entropy_with_logits(quality[bi, qi], target)

    def loss_cue(self, cues: torch.Tensor, frame: FrameBatch, a: TrackAssignment) -> torch.Tensor:
        """Class-weighted cross-entropy of (B, Q, NUM_CUE_LOGITS) cue logits of matched queries, per
        attribute over the agents it applies to, summed over attributes."""
        bi, qi = torch.nonzero(a.matched, as_tuple=True)
        mi = a.target_index[bi, qi]
        target, known = frame.gt_cues[bi, mi], frame.gt_cues_valid[bi, mi]  # (A, 3)
        total = cues.new_zeros(())
        for k, (part, weights) in enumerate(zip(cue_logit_slices(), self.cue_class_weights)):
            rows = known[:, k]
            if active():  # the weighted mean over the global batch: sum of w * ce over sum of w
                ce = F.cross_entropy(cues[bi[rows], qi[rows], part], target[rows, k], weight=weights.to(cues),
                                     reduction="none")
                total = total + batch_div(ce.sum(), weights.to(cues)[target[rows, k]].sum())
            elif rows.any():
                total = total + F.cross_entropy(cues[bi[rows], qi[rows], part], target[rows, k],
                                                weight=weights.to(cues))
        return total

    def loss_traj(self, out: FrameOutput, frame: FrameBatch, a: TrackAssignment) -> dict[str, torch.Tensor]:
        """The decoder's terms on matched queries whose agent has at least one future step."""
        bi, qi = torch.nonzero(a.matched, as_tuple=True)
        mi = a.target_index[bi, qi]
        has_future = frame.gt_future_valid[bi, mi].any(dim=1)
        bi, qi, mi = bi[has_future], qi[has_future], mi[has_future]
        # the decoder runs on these A queries alone, as A frames of one query (AgentContext.select)
        ai = torch.arange(len(bi), device=bi.device)
        target = TrajectoryTarget(ai, torch.zeros_like(ai), frame.gt_future[bi, mi], frame.gt_future_valid[bi, mi],
                                  out.agent_centre[bi, qi], out.agent_yaw[bi, qi])
        traj = self.decoder(self.agent_context(out.agents, bi, qi))
        return {f"traj_{k}": v for k, v in self.decoder.loss(traj, target).items()}

    def frame_terms(self, out: FrameOutput, frame: FrameBatch, a: TrackAssignment) -> dict[str, torch.Tensor]:
        """Unweighted loss terms of one frame."""
        layers = range(out.logits.shape[0]) if self.cfg.aux_layers else [out.logits.shape[0] - 1]
        per_layer = [(l, self.layer_assignment(out, frame, a, l)) for l in layers]
        cls = torch.stack([self.loss_cls(out.logits[l], out, frame, al) for l, al in per_layer]).mean()
        box = torch.stack([self.loss_box(out.codes[l], frame, al) for l, al in per_layer]).mean()
        terms = {"cls": cls, "box": box, **self.loss_image(out, frame)}
        if out.agents is not None:
            terms.update(self.loss_traj(out, frame, a))
        if out.cues is not None:
            terms["cue"] = self.loss_cue(out.cues, frame, a)
        if out.quality is not None:
            terms["quality"] = torch.stack([self.loss_quality(out.quality[l], out.codes[l], frame, al)
                                            for l, al in per_layer]).mean()
        return terms

    def loss_image(self, out: FrameOutput, frame: FrameBatch) -> dict[str, torch.Tensor]:
        """The image auxiliary head's terms (none when the model has no such head)."""
        if out.image is None:
            return {}
        target = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image,
                                 tuple(frame.images.shape[-2:]), tuple(out.image.heat.shape[-2:]), self.num_classes)
        heat_loss, depth_loss, offset_loss = heatmap_loss(out.image, target)
        terms = {"image_heat": heat_loss, "image_depth": depth_loss, "image_offset": offset_loss}
        if out.image.lamp is not None:
            lamps = lamp_cue_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.gt_cues, frame.gt_cues_valid,
                                     frame.ego_to_image, tuple(frame.images.shape[-2:]), tuple(out.image.lamp.shape[-2:]))
            terms["image_lamp"] = lamp_cue_loss(out.image.lamp, lamps, self.cue_class_weights)
        return terms

    def clip_loss(self, results: list[tuple[FrameOutput, TrackAssignment]], clip: ClipBatch) -> ClipLoss:
        """Weighted terms summed over the frames of a clip."""
        total, terms, matched = 0.0, {}, 0
        for (out, a), frame in zip(results, clip.frames):
            for name, value in self.frame_terms(out, frame, a).items():
                weighted = self.weight(name) * value
                total = total + weighted
                terms[name] = terms.get(name, 0.0) + float(weighted.detach())
            matched += int(a.matched.sum())
        return ClipLoss(total=total, terms=terms, num_matched=matched)

    def __call__(self, model: ViP3D, clip: ClipBatch, erase: float = 0.0, predict: bool = True) -> ClipLoss:
        """Run ``model`` over ``clip`` with this criterion's assignment and return the loss of its
        frames; ``erase`` is the track query erasing probability (ViP3D.forward_clip); without
        ``predict`` no trajectory terms (a detector's)."""
        return self.clip_loss(model.forward_clip(clip, self.assign, erase=erase, predict=predict), clip)


def quality_target(pred_xy: torch.Tensor, gt_xy: torch.Tensor, scale_m: float) -> torch.Tensor:
    """exp(-|pred_xy - gt_xy| / scale_m) for (..., 2) ground-plane centres [m]: 1 on the agent."""
    return torch.exp(-(pred_xy - gt_xy).norm(dim=-1) / scale_m)


def build_criterion(cfg: LossConfig, model: ViP3D, cue_class_weights: list[torch.Tensor] | None = None) -> ViP3DCriterion:
    """The criterion for ``model`` (its decoder supplies the trajectory terms; ``cue_class_weights``
    weigh the cue head's classes, ``vip3d.data.cues.cue_class_weights``)."""
    matcher = build_matcher(MATCH_CLS, MATCH_BOX, BOX_CODE_WEIGHTS, FOCAL_ALPHA, FOCAL_GAMMA)
    return ViP3DCriterion(cfg, matcher, model.decoder, model.cfg.head.num_classes, cue_class_weights,
                          model.agent_context)
