"""Baseline pipelines behind `vip3d predict --method ...`, run through the same results/eval path as ViP3D.

traditional-kf / traditional-centerpoint (the paper's "Traditional" column):
    ViP3D checkpoint's detector, run as a single-frame DETR3D (no track queries carried: every frame
    starts from an empty tracker state, so only the newborn detection queries fire)
    -> boxes in the global frame -> KalmanTracker or CenterPointTracker -> tracked past centres
    -> TrajectoryPredictor (trained on GT trajectories of the train split) with the map; a predictor
    with ``cue_frames`` k > 0 also reads each track's cue-head probabilities averaged over its last
    k frames (the hand-picked cue interface; the checkpoint needs ``HeadConfig.cue_head``).
trajectories / trajectories+queries (the paper's Table 2, prediction inputs): ViP3D's own query-based tracks, whose
    past centres (and detached agent queries) feed a separately trained TrajectoryPredictor instead of
    ViP3D's trajectory decoder: the non-differentiable interfaces.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from vip3d.baselines.inputs import build_agent_batch, concat_batches, frame_yaws, motion_yaws, to_global
from vip3d.baselines.predictor import TrajectoryPredictor, load_predictor
from vip3d.baselines.trackers import CenterPointTracker, Detections, KalmanTracker, Track, TrackerConfig
from vip3d.data.cues import NUM_CUE_LOGITS, cue_probabilities, mean_cues
from vip3d.data.dataset import scene_frames
from vip3d.data.geometry import matrix_to_quat
from vip3d.data.maps import cached_map_pieces
from vip3d.errors import UserError
from vip3d.global_frame import ego_to_global, frame_prediction_to_global, yaw_matrix
from vip3d.inference import StreamingInference
from vip3d.metrics.epa import match_agents
from vip3d.metrics.results_file import SamplePredictions
from vip3d.model.boxes import circle_nms, decode_boxes


def map_pieces(frame_reader, token: str, data_cfg):
    """The map pieces of the sample's location at the data config's resolution (None without a map)."""
    info = frame_reader.sample(token)
    path = frame_reader.map_path(info.location)
    return cached_map_pieces(path, data_cfg.map_resolution_m, data_cfg.vectors_per_polyline) if path.is_file() else None


def detect(model, frame, T_global_ego: np.ndarray, with_features: bool = False) -> Detections:
    """Single-frame detections of the ViP3D detector (empty track state, HeadConfig.nms_radius_m's
    circle NMS), global frame; with the cue head, each box's cue class probabilities."""

    state = model.tracker.initial_state(1, frame.images.device)
    out = model.forward_frame(frame, state)
    labels_q = out.logits[-1][0].argmax(-1)
    sel = circle_nms(out.codes[-1][0, :, :2], out.detection_scores[0], labels_q, model.cfg.head.nms_radius_m)
    boxes = decode_boxes(out.codes[-1][0, sel]).double().cpu().numpy()  # (Q', 9) ego
    scores = out.detection_scores[0, sel].double().cpu().numpy()
    labels = labels_q[sel].cpu().numpy()
    tr, size, rot, vel, _ = ego_to_global(boxes, np.zeros((len(boxes), 0, 0, 2)), T_global_ego)
    yaw_ego = np.arctan2(T_global_ego[1, 0], T_global_ego[0, 0])
    feats = out.query[0, sel].detach().cpu().numpy() if with_features else None
    cues = None if out.cues is None else cue_probabilities(out.cues[0, sel].double().cpu().numpy(), labels)
    return Detections(tr, size, boxes[:, 6] + yaw_ego, vel, labels, scores, feats, cues)


def _past(history: list, steps: int) -> np.ndarray:
    """(steps, 2) oldest first, NaN-padded, from a list of past xy."""
    out = np.full((steps, 2), np.nan)
    h = history[-steps:]
    if h:
        out[steps - len(h):] = np.array(h)
    return out


def _ego_yaw(T_global_ego: np.ndarray) -> float:
    return float(np.arctan2(T_global_ego[1, 0], T_global_ego[0, 0]))


@dataclass(frozen=True)
class TrackInputs:
    """What the trajectory predictor reads of A tracks, global frame (``track_inputs``).

    Attributes:
        xy: (A, 2) current centres [m]. heading: (A,) heading of each predictor frame [rad]
        (allocentric). labels: (A,). size_wlh: (A, 3) [m]. velocity: (A, 2) [m/s].
        past_xy: (A, Tp, 2) past centres, oldest first, NaN where unknown.
        cues: (A, NUM_CUE_LOGITS) each track's mean cue vector over its last k frames, or None.
    """

    xy: np.ndarray
    heading: np.ndarray
    labels: np.ndarray
    size_wlh: np.ndarray
    velocity: np.ndarray
    past_xy: np.ndarray
    cues: np.ndarray | None = None


def track_inputs(tracks: list[Track], past_steps: int, frame_heading: str = "box", step_s: float = 0.5,
                 cue_frames: int = 0) -> TrackInputs:
    """The predictor's inputs of ``tracks``: each track's box, velocity and reported past centres
    (and with ``cue_frames`` k > 0, ``mean_cues`` of its last k cue vectors).

    ``frame_heading``: the heading of an agent's predictor frame (allocentric): "box", the box's yaw;
    "motion", the direction of its track's motion over its past (``motion_yaws``; ``step_s``: seconds
    per past slot), the box's yaw where it barely moved."""
    xy = np.array([t.xyz[:2] for t in tracks]).reshape(-1, 2)
    yaw = np.array([t.yaw for t in tracks], dtype=np.float64)
    past = np.array([_past(t.history, past_steps) for t in tracks]).reshape(-1, past_steps, 2)
    heading = motion_yaws(xy, past, yaw, step_s) if frame_heading == "motion" else yaw
    cues = None
    if cue_frames:
        cues = np.array([mean_cues(t.cues[-cue_frames:]) for t in tracks]).reshape(-1, NUM_CUE_LOGITS)
    return TrackInputs(xy, heading, np.array([t.label for t in tracks]), np.array([t.size_wlh for t in tracks]),
                       np.array([t.velocity for t in tracks]), past, cues)


def predict_trajectories(predictor: TrajectoryPredictor, inputs: TrackInputs, pieces, ego_yaw: float,
                         queries: np.ndarray | None = None) -> tuple[np.ndarray, torch.Tensor]:
    """(A, K, T, 2) global trajectories and (A, K) mode logits of the predictor on ``inputs``."""
    cfg = predictor.cfg
    batch = build_agent_batch(cfg, pieces, inputs.xy, inputs.heading, inputs.labels, inputs.size_wlh,
                              inputs.velocity, inputs.past_xy, queries=queries, ego_yaw=ego_yaw, cues=inputs.cues)
    with torch.no_grad():
        local, logits = predictor(batch)
    return to_global(local.double().numpy(), inputs.xy, frame_yaws(cfg, inputs.heading, ego_yaw)), logits


def _predictions(tracks: list[Track], predictor: TrajectoryPredictor, pieces, use_queries: bool,
                 ego_yaw: float, frame_heading: str = "box", step_s: float = 0.5) -> SamplePredictions:
    """SamplePredictions of reported tracks with the predictor's trajectories (global frame); the
    predictor frames' heading as ``track_inputs``. The reported box keeps its yaw either way."""
    if not tracks:
        return SamplePredictions.empty()
    inputs = track_inputs(tracks, predictor.cfg.past_steps, frame_heading, step_s, predictor.cfg.cue_frames)
    trajs, logits = predict_trajectories(predictor, inputs, pieces, ego_yaw,
                                         np.array([t.feature for t in tracks]) if use_queries else None)
    ids = np.empty(len(tracks), dtype=object)
    ids[:] = [str(t.track_id) for t in tracks]
    scores = np.array([t.score for t in tracks])
    rot = np.array([matrix_to_quat(yaw_matrix(t.yaw)) for t in tracks])
    return SamplePredictions(np.array([t.xyz for t in tracks]), inputs.size_wlh, rot, inputs.velocity, inputs.labels,
                             scores, ids, scores.copy(), trajs, logits.softmax(-1).double().numpy())


class TraditionalPipeline:
    """Detector -> box tracker -> trajectory-only predictor."""

    def __init__(self, model, cfg, tracker, predictor: TrajectoryPredictor, reader, frame_heading: str = "box",
                 detections: dict[str, Detections] | None = None):
        """``detections``: sample token -> the detector's boxes, filled as frames run and read where
        there (the detector keeps no state across frames): a dict shared by the pipelines of one
        checkpoint on one dataset runs its detector once per frame. None: none kept."""
        self.model, self.cfg, self.tracker, self.predictor, self.reader = model, cfg, tracker, predictor, reader
        self.frame_heading, self.detections = frame_heading, detections
        self.reset()

    def reset(self) -> None:
        """New scene."""
        self.tracker.reset()
        self.last_time_s: float | None = None

    def tracks(self, frame, T_global_ego: np.ndarray) -> tuple[list[Track], float]:
        """One frame's reported tracks and the seconds since the last frame."""
        t = float(frame.timestamp_s[0])
        step_s = 0.5 if self.last_time_s is None else max(t - self.last_time_s, 1e-3)  # a keyframe step
        self.last_time_s = t
        token = frame.sample_token[0]
        det = None if self.detections is None else self.detections.get(token)
        if det is None:
            det = detect(self.model, frame, T_global_ego)
            if self.detections is not None:
                self.detections[token] = det
        return self.tracker.step(det, t), step_s

    def step(self, frame, T_global_ego: np.ndarray) -> SamplePredictions:
        """One frame."""
        tracks, step_s = self.tracks(frame, T_global_ego)
        pieces = map_pieces(self.reader, frame.sample_token[0], self.cfg.data)
        return _predictions(tracks, self.predictor, pieces, use_queries=False, ego_yaw=_ego_yaw(T_global_ego),
                            frame_heading=self.frame_heading, step_s=step_s)


class QueryTrackPipeline:
    """ViP3D's query-based tracks; trajectories from a separate predictor (Table 2 inputs)."""

    def __init__(self, model, cfg, predictor: TrajectoryPredictor | None, reader, use_queries: bool,
                 past_steps: int | None = None):
        self.stream = StreamingInference(model, cfg)
        self.model, self.cfg, self.predictor, self.reader, self.use_queries = model, cfg, predictor, reader, use_queries
        self.past_steps = past_steps if past_steps is not None else predictor.cfg.past_steps
        self.reset()

    def reset(self) -> None:
        """New scene."""
        self.stream.reset()
        self.history: dict[str, list] = {}
        self.last_prediction = None

    def tracks(self, frame, T_global_ego: np.ndarray) -> list[Track]:
        """ViP3D's reported tracks of this frame with their past centres (and query features)."""

        pred = self.stream.step(frame)
        self.last_prediction = pred  # the frame's ViP3D output, its head's trajectories among it
        g = frame_prediction_to_global(pred, T_global_ego)
        feats = pred.query_features.detach().cpu().numpy() if self.use_queries and len(pred) else None
        yaw = np.arctan2(T_global_ego[1, 0], T_global_ego[0, 0]) + pred.boxes[:, 6].double().cpu().numpy()
        out = []
        for i, tid in enumerate(g.tracking_ids):
            out.append(Track(int(tid), int(g.labels[i]), g.translation[i], g.size_wlh[i], float(yaw[i]),
                             g.velocity[i], float(g.scores[i]), history=list(self.history.get(tid, [])),
                             feature=None if feats is None else feats[i]))
        # history: one slot per frame, NaN where a track was not reported
        for tid in self.history:
            self.history[tid].append(np.full(2, np.nan))
        for i, tid in enumerate(g.tracking_ids):
            h = self.history.setdefault(tid, [np.full(2, np.nan)])
            h[-1] = g.translation[i, :2].copy()
            self.history[tid] = h[-self.past_steps:]
        return out

    def step(self, frame, T_global_ego: np.ndarray) -> SamplePredictions:
        """One frame: ViP3D tracks + the predictor's trajectories."""
        tracks = self.tracks(frame, T_global_ego)
        pieces = map_pieces(self.reader, frame.sample_token[0], self.cfg.data)
        return _predictions(tracks, self.predictor, pieces, use_queries=self.use_queries,
                            ego_yaw=_ego_yaw(T_global_ego))


def build_baseline_pipeline(method: str, model, cfg, predictor_path, device: str = "cpu", reader=None,
                            track_scores: tuple[float, float] | None = None, frame_heading: str = "box",
                            detections: dict[str, Detections] | None = None, checkpoint=None):
    """The pipeline of ``method`` (see vip3d.predict.METHODS); ``track_scores`` (birth, min) of the
    traditional trackers (None: the checkpoint's tracker birth_score and miss_score); ``frame_heading``
    of the traditional pipelines' predictor frame (``track_inputs``); ``detections``: their detector's
    boxes per sample token, shared across runs (``TraditionalPipeline``); ``checkpoint``: the path of
    ``model``, named in errors."""

    predictor = load_predictor(predictor_path, device)
    if reader is None:
        raise UserError("baseline pipelines need the dataset reader")
    cue_frames = predictor.cfg.cue_frames
    if cue_frames and method not in ("traditional-kf", "traditional-centerpoint"):
        raise UserError(f"{predictor_path}: method {method!r} reads no cues; this predictor reads them "
                        f"(cue_frames {cue_frames}): use a traditional method")
    if cue_frames and not cfg.model.head.cue_head:
        raise UserError(f"{predictor_path}: the predictor reads cues (cue_frames {cue_frames}) but the head of "
                        f"{checkpoint or 'the checkpoint'} has no cue head (HeadConfig.cue_head)")
    birth, low = track_scores or (cfg.model.track_rules.birth_score, cfg.model.track_rules.miss_score)
    tcfg = TrackerConfig(birth_score=birth, min_score=low, max_misses=cfg.model.track_rules.max_misses,
                         history_frames=predictor.cfg.past_steps, cue_frames=cue_frames)
    if method == "traditional-kf":
        return TraditionalPipeline(model, cfg, KalmanTracker(tcfg), predictor, reader, frame_heading, detections)
    if method == "traditional-centerpoint":
        return TraditionalPipeline(model, cfg, CenterPointTracker(tcfg), predictor, reader, frame_heading, detections)
    if method in ("trajectories", "trajectories+queries"):
        use_q = method == "trajectories+queries"
        if use_q != bool(predictor.cfg.query_dim):
            raise UserError(f"{predictor_path}: method {method!r} needs a predictor "
                            f"{'with' if use_q else 'without'} query inputs")
        return QueryTrackPipeline(model, cfg, predictor, reader, use_queries=use_q)
    raise UserError(f"unknown baseline method {method!r}")


def match_tracks(tracks: list[Track], agents: list, future_steps: int, threshold_m: float = 2.0) -> list[tuple[int, object]]:
    """(index into ``tracks``, GT agent) for each reported track matched to a GT agent of its class
    on the current centre (Hungarian, <= ``threshold_m``), among the agents with a future step in
    the first ``future_steps``."""
    pairs = []
    for label in (0, 1):
        idx = [i for i, t in enumerate(tracks) if t.label == label]
        ag = [a for a in agents if a.label == label]
        m = match_agents(np.array([tracks[i].xyz[:2] for i in idx]).reshape(-1, 2),
                         np.array([a.translation[:2] for a in ag]).reshape(-1, 2), threshold_m)
        pairs += [(idx[p], ag[g]) for g, p in enumerate(m) if p >= 0 and ag[g].future_valid[:future_steps].any()]
    return pairs


def matched_track_batch(pcfg, pieces, tracks: list[Track], pairs: list[tuple[int, object]], T_global_ego: np.ndarray,
                        use_queries: bool):
    """The predictor's AgentBatch of the matched tracks (``match_tracks``), their agents' GT futures
    the targets: the inputs are each track's own past centres (and its detached query)."""
    tr = [tracks[i] for i, _ in pairs]
    return build_agent_batch(
        pcfg, pieces, np.array([t.xyz[:2] for t in tr]), np.array([t.yaw for t in tr]),
        np.array([t.label for t in tr]), np.array([t.size_wlh for t in tr]),
        np.array([t.velocity for t in tr]), np.array([_past(t.history, pcfg.past_steps) for t in tr]),
        queries=np.array([t.feature for t in tr]) if use_queries else None,
        future_xy=np.array([a.future_xy[:pcfg.future_steps] for _, a in pairs]),
        future_valid=np.array([a.future_valid[:pcfg.future_steps] for _, a in pairs]),
        ego_yaw=_ego_yaw(T_global_ego))


def tracked_training_batch(model, cfg, reader, gt, split: str, pcfg, use_queries: bool,
                           match_threshold_m: float = 2.0, progress: bool = False):
    """Predictor training data from ViP3D's own tracks on ``split`` (Table 2 baselines, prediction inputs).

    ViP3D runs online over the split; each reported track matched to a GT agent (``match_tracks``)
    gives one sample (``matched_track_batch``).
    """

    pipe = QueryTrackPipeline(model, cfg, None, reader, use_queries, past_steps=pcfg.past_steps)
    batches = []
    frames = scene_frames(reader, split, cfg.data, new_scene=pipe.reset)
    if progress:
        frames = tqdm(frames, desc="tracks for predictor", unit="frame")
    with torch.no_grad():
        for frame in frames:
            token = frame.sample_token[0]
            T = reader.sample(token).T_global_ego
            tracks = pipe.tracks(frame, T)
            pairs = match_tracks(tracks, gt.agents(token), pcfg.future_steps, match_threshold_m)
            if pairs:
                batches.append(matched_track_batch(pcfg, map_pieces(reader, token, cfg.data), tracks, pairs, T,
                                                   use_queries))
    if not batches:
        raise UserError(f"ViP3D tracked no GT agent on split {split!r}: nothing to train the "
                        "Table 2 (prediction inputs) predictor on")
    return concat_batches(batches)
