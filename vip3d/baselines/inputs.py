"""Predictor inputs in the agent frame, from tracks (inference) or from ground truth (training).

The agent frame: origin at the agent's current centre, x along its heading (allocentric). Global
points p map to R(-yaw) (p - c). Map pieces come from vip3d.data.maps.polylines_near with the agent's
pose in place of the ego's, so they arrive in the agent frame, nearest first.
"""
from __future__ import annotations

import numpy as np
import torch

from vip3d.baselines.predictor import AgentBatch, PredictorConfig
from vip3d.data.cues import NUM_CUE_LOGITS, cue_classes, cue_one_hot, mean_cues
from vip3d.data.geometry import quat_yaw
from vip3d.data.maps import MapPieces, cached_map_pieces, polylines_near
from vip3d.errors import UserError


def agent_pose(xy: np.ndarray, yaw: float, z: float = 0.0) -> np.ndarray:
    """(4, 4) agent -> global transform of an agent at ``xy`` heading ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:3, 3] = [xy[0], xy[1], z]
    return t


def to_agent(points: np.ndarray, xy: np.ndarray, yaw: float) -> np.ndarray:
    """(..., 2) global points -> agent frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    rel = points - xy
    return np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], axis=-1)


def to_global(local: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(A, K, T, 2) agent-frame points of A agents at ``xy`` (A, 2), ``yaw`` (A,) -> global."""
    c, s = np.cos(yaw)[:, None, None], np.sin(yaw)[:, None, None]
    x, y = local[..., 0], local[..., 1]
    return np.stack([c * x - s * y + xy[:, None, None, 0], s * x + c * y + xy[:, None, None, 1]], axis=-1)


MOTION_MIN_SPEED_MPS = 0.5  # slower than this over its known past, an agent keeps its box yaw


def motion_yaws(xy: np.ndarray, past_xy: np.ndarray, box_yaw: np.ndarray, step_s: float,
                min_speed_mps: float = MOTION_MIN_SPEED_MPS) -> np.ndarray:
    """(A,) heading of each agent's motion: the direction from its oldest known past centre to its
    current one; its box yaw where it has no known past or moved slower than ``min_speed_mps``.

    Args:
        xy: (A, 2) current centres. past_xy: (A, Tp, 2) past centres, one per step of ``step_s``
            seconds, oldest first (slot Tp - 1 is one step back), NaN where unknown. box_yaw: (A,).
    """
    out = np.array(box_yaw, dtype=np.float64, copy=True).reshape(-1)
    past_xy = np.asarray(past_xy, dtype=np.float64)
    tp = past_xy.shape[1] if past_xy.ndim == 3 else 0
    for i in range(len(out)):
        known = np.flatnonzero(np.isfinite(past_xy[i]).all(axis=1)) if tp else []
        if not len(known):
            continue
        oldest = int(known[0])
        d = np.asarray(xy[i], dtype=np.float64) - past_xy[i, oldest]
        if np.linalg.norm(d) > min_speed_mps * (tp - oldest) * step_s:
            out[i] = float(np.arctan2(d[1], d[0]))
    return out


def frame_yaws(cfg: PredictorConfig, agent_yaw: np.ndarray, ego_yaw: float) -> np.ndarray:
    """(A,) heading of each agent's predictor frame: its own (allocentric) or the ego's (egocentric)."""
    agent_yaw = np.asarray(agent_yaw, dtype=np.float64)
    return agent_yaw if cfg.frame == "allocentric" else np.full(agent_yaw.shape, float(ego_yaw))


def build_agent_batch(cfg: PredictorConfig, pieces: MapPieces | None, xy: np.ndarray, yaw: np.ndarray,
                      labels: np.ndarray, size_wlh: np.ndarray, velocity: np.ndarray, past_xy: np.ndarray,
                      queries: np.ndarray | None = None, future_xy: np.ndarray | None = None,
                      future_valid: np.ndarray | None = None, ego_yaw: float = 0.0,
                      cues: np.ndarray | None = None) -> AgentBatch:
    """AgentBatch of A agents from global-frame arrays, in the predictor's frame.

    The frame's origin is each agent's centre; its x axis the agent's heading (cfg.frame
    "allocentric") or the ego's heading ``ego_yaw`` (cfg.frame "egocentric").

    Args:
        xy: (A, 2) current centres; yaw: (A,) headings; labels: (A,); size_wlh: (A, 3);
        velocity: (A, 2) global [m/s]; past_xy: (A, Tp, 2) global, oldest first, NaN where unknown;
        queries: (A, C) or None; future_xy: (A, T, 2) global or None; future_valid: (A, T) or None;
        cues: (A, NUM_CUE_LOGITS) cue vectors (``mean_cues``) or None.
    """
    a, tp = len(xy), cfg.past_steps
    yaw = frame_yaws(cfg, yaw, ego_yaw)
    past = np.zeros((a, tp, 2))
    past_valid = np.zeros((a, tp), dtype=bool)
    attrs = np.zeros((a, 6))
    s = cfg.map_polylines
    pieces_s = 10 if pieces is None else pieces.points.shape[1] - 1
    maps = np.zeros((a, s, pieces_s, cfg.map_features), dtype=np.float32)
    map_valid = np.zeros((a, s, pieces_s), dtype=bool)
    for i in range(a):
        p = np.asarray(past_xy[i], dtype=np.float64)[-tp:]
        ok = np.isfinite(p).all(axis=1)
        past[i, tp - len(p):] = np.where(ok[:, None], to_agent(np.nan_to_num(p), xy[i], yaw[i]), 0.0)
        past_valid[i, tp - len(p):] = ok
        c, sn = np.cos(yaw[i]), np.sin(yaw[i])
        v_local = [c * velocity[i][0] + sn * velocity[i][1], -sn * velocity[i][0] + c * velocity[i][1]]
        attrs[i] = [float(labels[i] == 0), float(labels[i] == 1), size_wlh[i][0], size_wlh[i][1], *v_local]
        if pieces is not None:
            maps[i], map_valid[i] = polylines_near(pieces, agent_pose(xy[i], yaw[i]), cfg.map_radius_m, s)
    f32 = lambda x: torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))  # noqa: E731
    fut = fut_ok = None
    if future_xy is not None:
        fut = f32(np.stack([to_agent(future_xy[i], xy[i], yaw[i]) for i in range(a)]).reshape(a, -1, 2)
                  * future_valid[..., None])
        fut_ok = torch.from_numpy(np.asarray(future_valid, dtype=bool))
    return AgentBatch(f32(past), torch.from_numpy(past_valid), f32(attrs), f32(maps), torch.from_numpy(map_valid),
                      None if queries is None else f32(queries), fut, fut_ok, None if cues is None else f32(cues))


def concat_batches(batches: list[AgentBatch]) -> AgentBatch:
    """One AgentBatch of all agents of ``batches``."""
    cat = lambda xs: None if xs[0] is None else torch.cat(xs)  # noqa: E731
    return AgentBatch(*(cat([getattr(b, f) for b in batches]) for f in AgentBatch.__dataclass_fields__))


def gt_past_xy(reader, agents, steps: int) -> np.ndarray:
    """(A, steps, 2) GT past centres of ``agents`` (GTAgent), global, oldest first, NaN where unannotated."""
    pasts = []
    for a in agents:
        p, ok = reader.trajectory(a.annotation_token, steps, forward=False)
        pasts.append(np.where(ok[:, None], p, np.nan)[::-1])
    return np.array(pasts).reshape(-1, steps, 2)


def gt_cue_vectors(reader, agents, frames: int) -> np.ndarray:
    """(A, NUM_CUE_LOGITS) GT cue vectors of ``agents`` (GTAgent): ``mean_cues`` of the one-hot cue
    classes of each agent's boxes at its last ``frames`` keyframes, this one included (fewer where
    it is younger or was not annotated), from the dataset's cue records (simscenes_cues.json)."""
    out = np.zeros((len(agents), NUM_CUE_LOGITS))
    for i, a in enumerate(agents):
        past = reader.chain(a.annotation_token, frames - 1, forward=False)
        anns = [(a.annotation_token, a.yaw)] + [(r["token"], quat_yaw(r["rotation"])) for _, r in past]
        out[i] = mean_cues(np.array([cue_one_hot(*cue_classes(reader.cues.get(tok), a.label, yaw))
                                     for tok, yaw in anns]))
    return out


def gt_training_batch(gt, split: str, cfg: PredictorConfig, resolution_m: float = 1.0,
                      vectors: int = 10) -> AgentBatch:
    """Predictor training data from the GT trajectories of a split (the traditional pipeline's); with
    ``cfg.cue_frames``, each agent's GT cue vector (``gt_cue_vectors``)."""
    if cfg.cue_frames and not gt.has_cues:
        raise UserError(f"{gt.reader.meta_dir / 'simscenes_cues.json'}: not found; a predictor with cue_frames "
                        f"{cfg.cue_frames} trains on the cue records of a SimScenes dataset")
    batches = []
    for token in gt.sample_tokens(split):
        agents = [a for a in gt.agents(token) if a.future_valid[:cfg.future_steps].any()]
        if not agents:
            continue
        info = gt.reader.sample(token)
        ego_yaw = float(np.arctan2(info.T_global_ego[1, 0], info.T_global_ego[0, 0]))
        path = gt.reader.map_path(info.location)
        pieces = cached_map_pieces(path, resolution_m, vectors) if path.is_file() else None
        batches.append(build_agent_batch(
            cfg, pieces, np.array([a.translation[:2] for a in agents]), np.array([a.yaw for a in agents]),
            np.array([a.label for a in agents]), np.array([a.size_wlh for a in agents]),
            np.nan_to_num(np.array([a.velocity for a in agents])), gt_past_xy(gt.reader, agents, cfg.past_steps),  # unknown (NaN): 0, as the detector is taught
            future_xy=np.array([a.future_xy[:cfg.future_steps] for a in agents]),
            future_valid=np.array([a.future_valid[:cfg.future_steps] for a in agents]), ego_yaw=ego_yaw,
            cues=gt_cue_vectors(gt.reader, agents, cfg.cue_frames) if cfg.cue_frames else None))
    if not batches:
        raise UserError(f"split {split!r} has no agent with a future to train the trajectory predictor on")
    return concat_batches(batches)
