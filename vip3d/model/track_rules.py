"""The inference-time track rules: which of a frame's queries are reported and carried as tracks.

The query tracker (model/tracker.py) holds the paper's part: track queries, their memory bank and
propagation. What decides a track's life at inference is here, with its own config
(``TrackRulesConfig``), in the order ``StreamingInference.step`` applies it to a frame:

1. ``snap``: before the decoder refines a track query, its propagated reference point moves to the
   nearest same-class heatmap proposal within ``snap_radius_m`` (also in training: it is part of
   ``ViP3D.decode``).
2. the birth pass: with ``birth_pass`` SEPARATE the newborn candidates are the frame's detection
   queries decoded again without tracks (``vip3d.model.vip3d.with_newborns``).
3. ``rule_scores``: the score the rules read, the class probability or the reported box's.
4. ``keep``: birth (score >= birth_score), miss (score < miss_score, or not snapped with
   ``miss_unsnapped``), merging of duplicate tracks (``merge_radius_m``), suppression of newborns
   near live tracks (``birth_suppress_m``), kill after ``max_misses``, re-identification of a
   missed track by a newborn (``reid_radius_m``), new ids.
5. ``reported_velocity``: with MOTION a moved track reports its displacement / time as velocity.

Why each rule exists and what it measured: results/settings.md.
"""
from __future__ import annotations

import torch

from vip3d.config import BirthPass, ReportedVelocity, RuleScore, TrackRulesConfig
from vip3d.model.boxes import circle_nms
from vip3d.model.tracker import QueryTracker, TrackState

#: the heatmap probability a proposal needs to take a track's reference point (``snap``)
SNAP_MIN_PEAK = 0.1
#: a track has moved when its displacement exceeds this speed times the time it took [m/s]
MOVING_MIN_SPEED_MPS = 0.5


def snap(cfg: TrackRulesConfig, ref: torch.Tensor, state: TrackState, points: torch.Tensor, labels: torch.Tensor,
         peaks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, Qt, 3) propagated reference points ``ref``, each moved to the nearest proposal
    ``points`` (B, P, 3) [m] of its track's class (``labels`` (B, P)) within snap_radius_m in
    the ground plane whose peak probability ``peaks`` (B, P) reaches SNAP_MIN_PEAK; unchanged
    where there is none (and everywhere with snap_radius_m 0). Proposals may be shared.
    Also returns (B, Qt) bool: which tracks snapped."""
    if cfg.snap_radius_m <= 0 or ref.shape[1] == 0 or points.shape[1] == 0:
        return ref, torch.zeros(ref.shape[:2], dtype=torch.bool, device=ref.device)
    dist = torch.cdist(ref[..., :2].double(), points[..., :2].double())  # (B, Qt, P)
    ok = (dist < cfg.snap_radius_m) & (state.label.unsqueeze(2) == labels.unsqueeze(1)) \
        & (peaks >= SNAP_MIN_PEAK).unsqueeze(1)
    nearest = torch.where(ok, dist, torch.full_like(dist, float("inf"))).argmin(dim=2)  # (B, Qt)
    target = points.gather(1, nearest.unsqueeze(-1).expand(-1, -1, 3)).to(ref.dtype)
    snapped = ok.any(dim=2) & state.valid
    return torch.where(snapped.unsqueeze(-1), target.detach(), ref), snapped


def rule_scores(cfg: TrackRulesConfig, out) -> torch.Tensor:
    """(B, Q) the scores the birth / miss rules read from a FrameOutput ``out``."""
    return out.detection_scores if cfg.rule_score is RuleScore.DETECTION else out.scores


def keep(cfg: TrackRulesConfig, state: TrackState, scores: torch.Tensor, query_valid: torch.Tensor,
         centres: torch.Tensor | None = None, labels: torch.Tensor | None = None,
         snapped: torch.Tensor | None = None):
    """Birth / miss / kill rules on this frame's scores (B, Q) (track slots first).

    With ``centres`` (B, Q, 2) [m] and ``labels`` (B, Q), a newborn candidate is suppressed within
    ``birth_suppress_m`` of a same-class track alive this frame (with birth_pass SEPARATE, of
    any live track, a missed one too) or of a higher-scoring newborn, and a track within
    ``merge_radius_m`` of an older same-class track alive this frame is killed, and a newborn
    within ``reid_radius_m`` of a same-class track missed this frame takes over its id (the
    missed track is killed).
    With ``snapped`` (B, Qt) (``snap``) and ``miss_unsnapped``, a track that did not snap is missed.

    Returns keep (B, Q), track_id (B, Q), misses (B, Q), reported (B, Q) and next_id (B,):
    a newborn query with score >= birth_score starts a track with a new id; a track scoring
    below miss_score counts a miss and is killed after max_misses consecutive misses;
    ``reported`` marks the tracks shown this frame (newborns and tracks not missed now).
    """
    b, q = scores.shape
    qt = state.num_slots
    is_track = torch.zeros(b, q, dtype=torch.bool, device=scores.device)
    is_track[:, :qt] = state.valid
    newborn = torch.zeros_like(is_track)
    newborn[:, qt:] = scores[:, qt:] >= cfg.birth_score
    newborn &= query_valid
    hit = is_track & (scores >= cfg.miss_score)
    if snapped is not None and cfg.miss_unsnapped and qt:
        hit[:, :qt] &= snapped
    located = centres is not None and labels is not None
    merged = torch.zeros_like(hit)
    if located and cfg.merge_radius_m > 0 and qt:
        merged = merge_duplicates(cfg, hit, centres, labels)
        hit &= ~merged
    if located and cfg.birth_suppress_m > 0:
        live = is_track & ~merged if cfg.birth_pass is BirthPass.SEPARATE else hit
        newborn = suppress_births(cfg, newborn, live, scores, centres, labels)
    misses = torch.zeros(b, q, dtype=torch.long, device=scores.device)
    misses[:, :qt] = torch.where(hit[:, :qt], 0, state.misses + 1)
    alive = is_track & (misses < cfg.max_misses) & ~merged
    track_id = torch.zeros(b, q, dtype=torch.long, device=scores.device)
    track_id[:, :qt] = state.track_id
    reid = torch.zeros_like(newborn)
    if located and cfg.reid_radius_m > 0 and qt:
        reid, slot = reidentify(cfg, newborn, is_track & ~hit & ~merged, scores, centres, labels)
        alive[torch.nonzero(reid)[:, 0], slot[reid]] = False  # the missed track handed its id on
        track_id = torch.where(reid, torch.gather(track_id, 1, slot), track_id)
    fresh = newborn & ~reid
    # new ids in query order: next_id, next_id + 1, ...
    rank = torch.cumsum(fresh.long(), dim=1) - 1
    track_id = torch.where(fresh, state.next_id[:, None] + rank, track_id)
    next_id = state.next_id + fresh.sum(dim=1)
    return alive | newborn, track_id, misses, hit | newborn, next_id


def merge_duplicates(cfg: TrackRulesConfig, hit: torch.Tensor, centres: torch.Tensor,
                     labels: torch.Tensor) -> torch.Tensor:
    """(B, Q) the tracks among ``hit`` within merge_radius_m of an older same-class track of
    ``hit`` that is not itself merged: circle NMS ranked by age (track slots are in birth
    order, oldest first)."""
    merged = torch.zeros_like(hit)
    for b in range(hit.shape[0]):
        idx = torch.nonzero(hit[b]).flatten()
        age_rank = -idx.to(centres.dtype)  # older slots rank higher
        kept = circle_nms(centres[b, idx], age_rank, labels[b, idx], cfg.merge_radius_m)
        merged[b, idx[~kept]] = True
    return merged


def suppress_births(cfg: TrackRulesConfig, newborn, live, scores, centres, labels):
    """``newborn`` (B, Q) without the candidates within birth_suppress_m of a same-class track
    of ``live`` or of a better-scoring candidate kept before them."""
    out = torch.zeros_like(newborn)
    for b in range(newborn.shape[0]):
        taken = torch.nonzero(live[b]).flatten().tolist()  # live tracks, then the births kept so far
        for q in sorted(torch.nonzero(newborn[b]).flatten().tolist(), key=lambda i: -float(scores[b, i])):
            idx = torch.tensor(taken, dtype=torch.long)
            near = ((centres[b, idx] - centres[b, q]).norm(dim=-1) < cfg.birth_suppress_m) \
                & (labels[b, idx] == labels[b, q])
            if not bool(near.any()):
                out[b, q] = True
                taken.append(q)
    return out


def reidentify(cfg: TrackRulesConfig, newborn, lost, scores, centres, labels) -> tuple[torch.Tensor, torch.Tensor]:
    """For each newborn of ``newborn`` (B, Q), the nearest same-class track of ``lost`` within
    reid_radius_m that no better-scoring newborn took: (B, Q) bool whether it found one and
    (B, Q) int64 that track's slot (0 where it found none)."""
    found = torch.zeros_like(newborn)
    slot = torch.zeros(newborn.shape, dtype=torch.long, device=newborn.device)
    for b in range(newborn.shape[0]):
        free = torch.nonzero(lost[b]).flatten()
        for q in sorted(torch.nonzero(newborn[b]).flatten().tolist(), key=lambda i: -float(scores[b, i])):
            if not len(free):
                break
            dist = (centres[b, free] - centres[b, q]).norm(dim=-1)
            dist[labels[b, free] != labels[b, q]] = float("inf")
            nearest = int(dist.argmin())
            if float(dist[nearest]) < cfg.reid_radius_m:
                found[b, q], slot[b, q] = True, free[nearest]
                free = torch.cat([free[:nearest], free[nearest + 1:]])
    return found, slot


def moved(state: TrackState, centre_ego: torch.Tensor, T_global_ego: torch.Tensor,
          timestamp_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``QueryTracker.motion`` of the track slots and (B, Qt) bool which of them moved: a
    displacement above MOVING_MIN_SPEED_MPS times the time it took."""
    disp, elapsed, has_past = QueryTracker.motion(state, centre_ego, T_global_ego, timestamp_s)
    moving = has_past & (elapsed > 0) & (disp.norm(dim=-1) > MOVING_MIN_SPEED_MPS * elapsed)
    return disp, elapsed, moving


def motion_yaw(state: TrackState, centre_ego: torch.Tensor, box_yaw: torch.Tensor, T_global_ego: torch.Tensor,
               timestamp_s: torch.Tensor) -> torch.Tensor:
    """(B, Q) ``box_yaw`` [rad, ego frame] with each track slot that moved (``moved``) turned to its
    direction of motion over its kept centres: the x axis of PredictionConfig.frame_heading MOTION's
    allocentric frame (newborns and tracks that did not move keep their box's yaw). Without gradient."""
    qt = state.num_slots
    if qt == 0:
        return box_yaw
    disp, _, moving = moved(state, centre_ego, T_global_ego, timestamp_s)
    heading = torch.atan2(disp[..., 1], disp[..., 0]).to(box_yaw.dtype)
    return torch.cat([torch.where(moving, heading, box_yaw[:, :qt]), box_yaw[:, qt:]], dim=1)


def reported_velocity(cfg: TrackRulesConfig, state: TrackState, centre_ego: torch.Tensor, velocity: torch.Tensor,
                      T_global_ego: torch.Tensor, timestamp_s: torch.Tensor) -> torch.Tensor:
    """(B, Q, 2) the reported boxes' velocity [m/s, ego frame]: ``velocity`` (the decoder's), with
    reported_velocity MOTION each track slot that moved (``moved``) given its displacement
    divided by the time it took."""
    qt = state.num_slots
    if cfg.reported_velocity is not ReportedVelocity.MOTION or qt == 0:
        return velocity
    disp, elapsed, moving = moved(state, centre_ego, T_global_ego, timestamp_s)
    speed = (disp / elapsed.clamp_min(1e-6).unsqueeze(-1)).to(velocity.dtype)
    tracks = torch.where(moving.unsqueeze(-1), speed, velocity[:, :qt])
    return torch.cat([tracks, velocity[:, qt:]], dim=1)
