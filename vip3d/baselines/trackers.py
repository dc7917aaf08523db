"""Box trackers of the traditional pipeline: a constant-velocity Kalman filter and CenterPoint's greedy tracker.

Both take one frame of detections at a time (global frame) and return the tracks reported in that
frame, with the same life-cycle rules as ViP3D's track rules (vip3d/model/track_rules.py):
a detection with score >= ``birth_score`` that matches no track starts one; a track without a match
this frame is not reported and is killed after ``max_misses`` consecutive misses; detections below
``min_score`` are ignored. Association is per class, on centre distance, gated by ``gate_m``.

Kalman filter (state [x, y, vx, vy], constant velocity, dt from the timestamps):
    predict:  x <- F x,  P <- F P F^T + Q,  F = [[I, dt I], [0, I]],
              Q = q^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]]   (white acceleration, q [m/s^2])
    update:   K = P H^T (H P H^T + R)^-1,  x <- x + K (z - H x),  P <- (I - K H) P,  H = [I, 0], R = r^2 I
    association: Hungarian on ||H x_pred - z|| (the classical AB3DMOT recipe, with centre distance
    instead of 3D IoU).
CenterPoint (Yin et al. 2021): each detection is moved back by its predicted velocity,
    z - v dt, and matched greedily, highest score first, to the nearest unmatched track's last position.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vip3d.data.cues import NUM_CUE_LOGITS
from vip3d.metrics.assignment import match_with_gating


@dataclass(frozen=True)
class Detections:
    """One frame of detections, global frame.

    Attributes:
        xyz: (N, 3) centres [m]. size_wlh: (N, 3). yaw: (N,) [rad]. velocity: (N, 2) [m/s].
        labels: (N,) int. scores: (N,).
        features: (N, C) optional per-detection features (e.g. agent queries), or None.
        cues: (N, NUM_CUE_LOGITS) optional per-attribute cue class probabilities, zeros for the
            attributes a class lacks (vip3d.data.cues.cue_probabilities), or None.
    """

    xyz: np.ndarray
    size_wlh: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray
    labels: np.ndarray
    scores: np.ndarray
    features: np.ndarray | None = None
    cues: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.scores)


@dataclass(frozen=True)
class TrackerConfig:
    """Life cycle and gating of the box trackers.

    Attributes:
        birth_score: unmatched detections at or above this start a track.
        min_score: detections below this are dropped before association.
        max_misses: a track missed this many consecutive frames is removed.
        gate_m: (vehicle, pedestrian) largest association distance [m].
        process_noise_mps2: q, white-acceleration noise of the Kalman filter [m/s^2].
        measurement_noise_m: r, position noise of a detection [m].
        history_frames: past positions kept per track (what the predictor sees).
        cue_frames: per-frame cue vectors kept per track (the predictor's cue_frames; 0: none kept).
    """

    birth_score: float = 0.4
    min_score: float = 0.35
    max_misses: int = 5
    gate_m: tuple[float, float] = (4.0, 2.0)
    process_noise_mps2: float = 2.0
    measurement_noise_m: float = 0.5
    history_frames: int = 4
    cue_frames: int = 0


@dataclass
class Track:
    """A live track: id, class, latest box and its past centres (one per frame, NaN when missed) and
    cue vectors (one per frame, this one included, zeros when missed or unknown)."""

    track_id: int
    label: int
    xyz: np.ndarray
    size_wlh: np.ndarray
    yaw: float
    velocity: np.ndarray
    score: float
    misses: int = 0
    history: list = field(default_factory=list)  # past xy (2,) per frame, oldest first; NaN = missed
    state: np.ndarray | None = None  # Kalman filter mean (4,)
    cov: np.ndarray | None = None  # Kalman filter covariance (4, 4)
    feature: np.ndarray | None = None
    cues: list = field(default_factory=list)  # (NUM_CUE_LOGITS,) per frame, oldest first; zeros = unknown


class _BaseTracker:
    """Shared bookkeeping: births, misses, deaths, history."""

    def __init__(self, cfg: TrackerConfig = TrackerConfig()):
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        """Forget all tracks (new scene)."""
        self.tracks: list[Track] = []
        self.next_id = 0
        self.last_time_s: float | None = None

    def step(self, det: Detections, time_s: float) -> list[Track]:
        """Associate one frame; returns the tracks matched in this frame."""
        dt = 0.5 if self.last_time_s is None else max(time_s - self.last_time_s, 1e-3)
        self.last_time_s = time_s
        keep = det.scores >= self.cfg.min_score
        idx = np.flatnonzero(keep)
        for t in self.tracks:  # the frame that is ending becomes history
            t.history.append(t.xyz[:2].copy() if t.misses == 0 else np.full(2, np.nan))
            t.history = t.history[-self.cfg.history_frames:]
        self._predict(dt)
        pairs = self._associate(det, idx, dt)
        matched_t = set()
        matched_d = set()
        for ti, di in pairs:
            self._update(self.tracks[ti], det, di)
            matched_t.add(ti)
            matched_d.add(di)
        for ti, t in enumerate(self.tracks):
            if ti not in matched_t:
                t.misses += 1
                self._keep_cue(t, None)
        self.tracks = [t for t in self.tracks if t.misses < self.cfg.max_misses]
        born = []
        for di in idx:
            if di not in matched_d and det.scores[di] >= self.cfg.birth_score:
                born.append(self._birth(det, di))
        self.tracks.extend(born)
        return [t for t in self.tracks if t.misses == 0]

    def _birth(self, det: Detections, i: int) -> Track:
        t = Track(self.next_id, int(det.labels[i]), det.xyz[i].copy(), det.size_wlh[i].copy(), float(det.yaw[i]),
                  det.velocity[i].copy(), float(det.scores[i]),
                  feature=None if det.features is None else det.features[i])
        self.next_id += 1
        self._keep_cue(t, None if det.cues is None else det.cues[i])
        self._init_state(t)
        return t

    def _keep_cue(self, t: Track, cue: np.ndarray | None) -> None:
        """Append this frame's cue vector (None: unknown, zeros) to the track's last ``cue_frames``."""
        if self.cfg.cue_frames:
            t.cues.append(np.zeros(NUM_CUE_LOGITS) if cue is None else np.asarray(cue, dtype=np.float64))
            t.cues = t.cues[-self.cfg.cue_frames:]

    def _copy_box(self, t: Track, det: Detections, i: int) -> None:
        t.size_wlh, t.yaw, t.score, t.misses = det.size_wlh[i].copy(), float(det.yaw[i]), float(det.scores[i]), 0
        t.xyz = np.array([t.xyz[0], t.xyz[1], det.xyz[i, 2]])
        if det.features is not None:
            t.feature = det.features[i]
        self._keep_cue(t, None if det.cues is None else det.cues[i])

    def _gate(self, label: int) -> float:
        return self.cfg.gate_m[min(int(label), len(self.cfg.gate_m) - 1)]

    # hooks
    def _init_state(self, t: Track) -> None:
        pass

    def _predict(self, dt: float) -> None:
        pass

    def _associate(self, det: Detections, idx: np.ndarray, dt: float) -> list[tuple[int, int]]:
        raise NotImplementedError

    def _update(self, t: Track, det: Detections, i: int) -> None:
        raise NotImplementedError


class KalmanTracker(_BaseTracker):
    """Constant-velocity Kalman filter per track, Hungarian association on predicted centres."""

    def _init_state(self, t: Track) -> None:
        t.state = np.array([t.xyz[0], t.xyz[1], t.velocity[0], t.velocity[1]], dtype=np.float64)
        r2 = self.cfg.measurement_noise_m ** 2
        t.cov = np.diag([r2, r2, 4.0, 4.0])  # velocity from one detection: a few m/s uncertain

    def _predict(self, dt: float) -> None:
        q2 = self.cfg.process_noise_mps2 ** 2
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q = q2 * np.array([[dt ** 4 / 4, 0, dt ** 3 / 2, 0], [0, dt ** 4 / 4, 0, dt ** 3 / 2],
                           [dt ** 3 / 2, 0, dt ** 2, 0], [0, dt ** 3 / 2, 0, dt ** 2]])
        for t in self.tracks:
            t.state = f @ t.state
            t.cov = f @ t.cov @ f.T + q
            t.xyz = np.array([t.state[0], t.state[1], t.xyz[2]])
            t.velocity = t.state[2:].copy()

    def _associate(self, det: Detections, idx: np.ndarray, dt: float) -> list[tuple[int, int]]:
        if not self.tracks or len(idx) == 0:
            return []
        pred = np.array([t.xyz[:2] for t in self.tracks])
        d = np.linalg.norm(pred[:, None] - det.xyz[idx, None, :2].transpose(1, 0, 2), axis=-1)  # (Tk, Nd)
        labels_t = np.array([t.label for t in self.tracks])
        gates = np.array([self._gate(lbl) for lbl in labels_t])
        d[(labels_t[:, None] != det.labels[idx][None]) | (d > gates[:, None])] = np.inf
        rows, cols = match_with_gating(d)
        return [(int(r), int(idx[c])) for r, c in zip(rows, cols)]

    def _update(self, t: Track, det: Detections, i: int) -> None:
        h = np.zeros((2, 4))
        h[0, 0] = h[1, 1] = 1.0
        r = self.cfg.measurement_noise_m ** 2 * np.eye(2)
        s = h @ t.cov @ h.T + r
        k = t.cov @ h.T @ np.linalg.inv(s)
        t.state = t.state + k @ (det.xyz[i, :2] - h @ t.state)
        t.cov = (np.eye(4) - k @ h) @ t.cov
        self._copy_box(t, det, i)
        t.xyz[:2] = t.state[:2]
        t.velocity = t.state[2:].copy()


class CenterPointTracker(_BaseTracker):
    """CenterPoint's tracker: detections moved back by their velocity, greedy nearest-track matching."""

    def _associate(self, det: Detections, idx: np.ndarray, dt: float) -> list[tuple[int, int]]:
        if not self.tracks or len(idx) == 0:
            return []
        last = np.array([t.xyz[:2] for t in self.tracks])
        labels_t = np.array([t.label for t in self.tracks])
        taken = np.zeros(len(self.tracks), bool)
        pairs = []
        for di in idx[np.argsort(-det.scores[idx], kind="stable")]:
            back = det.xyz[di, :2] - det.velocity[di] * dt
            d = np.linalg.norm(last - back, axis=1)
            d[taken | (labels_t != det.labels[di])] = np.inf
            ti = int(np.argmin(d))
            if np.isfinite(d[ti]) and d[ti] <= self._gate(det.labels[di]):
                taken[ti] = True
                pairs.append((ti, int(di)))
        return pairs

    def _update(self, t: Track, det: Detections, i: int) -> None:
        self._copy_box(t, det, i)
        t.xyz = det.xyz[i].copy()
        t.velocity = det.velocity[i].copy()
