"""nuScenes tracking metrics (AMOTA, AMOTP, IDS, MOTA, MOTP, recall) with a CLEAR-MOT accumulator.

Re-implements nuscenes.eval.tracking (algo.TrackingEvaluation with motmetrics 1.4.0's
``MOTAccumulator.update``) in numpy, for one class:

Per frame of a scene (``ClearMotAccumulator.update``), with d(o, h) the centre distance, pairs with
d >= 2.0 m forbidden:
  1. carry forward: a GT object whose last matched hypothesis is present and allowed stays matched
     (MATCH);
  2. the remaining objects and hypotheses are matched by Hungarian assignment on d, maximising the
     number of allowed pairs first; a pair is a SWITCH when the object was last matched to another
     hypothesis (ever before in this scene), else a MATCH;
  3. unmatched objects are MISSes, unmatched hypotheses FPs.
The object -> hypothesis memory lives for one scene.

Per score threshold: MOTAR = max(0, 1 - (IDS + FP + FN - (1 - r) P) / (r P)) with r = TP / P the
measured recall (TP = MATCH events, SWITCHes excluded, P = GT boxes), MOTP = mean distance over MATCH
and SWITCH events, MOTA = max(0, 1 - (FN + IDS + FP) / P).

AMOTA / AMOTP: 40 recall levels linspace(0.1, 1); each level's score threshold is interpolated from the
scores of the true positives of an unthresholded pass; unreached levels get the worst value (MOTAR 0,
MOTP 2 m), as do levels whose MOTAR is undefined; AMOTA/AMOTP are the means. IDS, MOTA, MOTP and
recall are reported at the threshold with the best MOTA (the highest-recall one among equals).

Before this, like the devkit's loaders: every predicted box's score is replaced by the mean score of
its track in the scene (``average_track_scores``), and GT and predicted tracks are linearly
interpolated over the keyframes they skip (``interpolate_tracks``). Both work per class here.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from vip3d.metrics.assignment import match_with_gating


@dataclass(frozen=True)
class TrackingFrame:
    """Boxes of one class at one keyframe of a scene (x, y in the global frame, metres).

    Attributes:
        gt_ids: (G,) GT instance ids (any hashable scalars, unique in the frame).
        gt_xy: (G, 2) GT centres.
        pred_ids: (P,) predicted track ids.
        pred_xy: (P, 2) predicted centres.
        pred_scores: (P,) tracking scores.
    """

    gt_ids: np.ndarray
    gt_xy: np.ndarray
    pred_ids: np.ndarray
    pred_xy: np.ndarray
    pred_scores: np.ndarray

    @staticmethod
    def build(gt_ids, gt_xy, pred_ids, pred_xy, pred_scores) -> TrackingFrame:
        """Frame from array-likes; empty inputs become correctly shaped empty arrays."""
        return TrackingFrame(np.asarray(gt_ids, dtype=object).reshape(-1),
                             np.asarray(gt_xy, dtype=np.float64).reshape(-1, 2),
                             np.asarray(pred_ids, dtype=object).reshape(-1),
                             np.asarray(pred_xy, dtype=np.float64).reshape(-1, 2),
                             np.asarray(pred_scores, dtype=np.float64).reshape(-1))


@dataclass
class MotCounts:
    """CLEAR-MOT event counts summed over frames."""

    num_objects: int = 0
    num_matches: int = 0
    num_switches: int = 0
    num_false_positives: int = 0
    num_misses: int = 0
    distance_sum_m: float = 0.0
    match_scores: list = field(default_factory=list)  # scores of MATCH hypotheses (threshold search)

    @property
    def motar(self) -> float:
        """MOTAR (alpha 1), NaN without a match."""
        p = self.num_objects
        recall = self.num_matches / p if p else 0.0
        if recall * p == 0:
            return float("nan")
        num = self.num_misses + self.num_switches + self.num_false_positives - (1 - recall) * p
        return float(max(0.0, 1 - num / (recall * p)))

    @property
    def motp(self) -> float:
        """Mean distance [m] of matched pairs (MATCH + SWITCH); NaN without one."""
        n = self.num_matches + self.num_switches
        return self.distance_sum_m / n if n else float("nan")

    @property
    def mota(self) -> float:
        """MOTA clipped at 0 (the devkit's mota_custom)."""
        if self.num_objects == 0:
            return float("nan")
        return float(max(0.0, 1 - (self.num_misses + self.num_switches + self.num_false_positives)
                         / self.num_objects))

    @property
    def recall(self) -> float:
        """(matches + switches) / GT boxes, motmetrics' recall."""
        n = self.num_matches + self.num_switches
        return n / self.num_objects if self.num_objects else float("nan")


class ClearMotAccumulator:
    """Frame-by-frame CLEAR-MOT association for one scene (motmetrics' MOTAccumulator.update)."""

    def __init__(self) -> None:
        self.last_match: dict = {}  # GT id -> hypothesis id it was last matched to
        self.counts = MotCounts()

    def update(self, gt_ids: np.ndarray, pred_ids: np.ndarray, dist: np.ndarray,
               pred_scores: np.ndarray | None = None) -> None:
        """Add one frame. dist: (G, P) distances [m], NaN/inf for pairs that may not match."""
        g, p = len(gt_ids), len(pred_ids)
        dist = np.asarray(dist, dtype=np.float64).reshape(g, p).copy()
        gt_done = np.zeros(g, bool)
        pred_done = np.zeros(p, bool)
        c = self.counts
        c.num_objects += g
        if g and p:
            slots: dict = {}  # hypothesis id -> its indices in this frame, in order
            for j, h in enumerate(pred_ids):
                slots.setdefault(h, []).append(j)
            for i in range(g):  # 1. keep established correspondences
                prev = self.last_match.get(gt_ids[i], None)
                js = [j for j in slots.get(prev, ()) if not pred_done[j]] if prev is not None else []
                if js and np.isfinite(dist[i, js[0]]):
                    j = js[0]
                    gt_done[i] = pred_done[j] = True
                    self._record(i, j, dist[i, j], pred_scores, switch=False)
            dist[gt_done, :] = np.nan
            dist[:, pred_done] = np.nan
            for i, j in zip(*match_with_gating(dist)):  # 2. assign the rest
                o = gt_ids[i]
                switch = o in self.last_match and self.last_match[o] != pred_ids[j]
                gt_done[i] = pred_done[j] = True
                self.last_match[o] = pred_ids[j]
                self._record(i, j, dist[i, j], pred_scores, switch=switch)
        c.num_misses += int((~gt_done).sum())
        c.num_false_positives += int((~pred_done).sum())

    def _record(self, i: int, j: int, d: float, pred_scores, switch: bool) -> None:
        c = self.counts
        c.distance_sum_m += float(d)
        if switch:
            c.num_switches += 1
        else:
            c.num_matches += 1
            if pred_scores is not None:
                c.match_scores.append(float(pred_scores[j]))


def _distances(f: TrackingFrame, dist_th_m: float) -> np.ndarray:
    """(G, P) centre distances of a frame, NaN where >= the threshold (may not match)."""
    if len(f.gt_ids) == 0 or len(f.pred_ids) == 0:
        return np.zeros((len(f.gt_ids), len(f.pred_ids)))
    d = np.linalg.norm(f.gt_xy[:, None] - f.pred_xy[None], axis=-1)
    d[d >= dist_th_m] = np.nan
    return d


def accumulate(scenes: Sequence[Sequence[TrackingFrame]], dist_th_m: float = 2.0,
               score_threshold: float | None = None, distances: list | None = None) -> MotCounts:
    """CLEAR-MOT counts over scenes, keeping predictions with score >= ``score_threshold``.

    ``distances`` (per scene, per frame: ``_distances``) may be passed to reuse them across thresholds.
    """
    total = MotCounts()
    for s_idx, frames in enumerate(scenes):
        acc = ClearMotAccumulator()
        for f_idx, f in enumerate(frames):
            keep = np.ones(len(f.pred_ids), bool) if score_threshold is None else f.pred_scores >= score_threshold
            if len(f.gt_ids) == 0 and not keep.any():
                continue
            d = distances[s_idx][f_idx] if distances is not None else _distances(f, dist_th_m)
            acc.update(f.gt_ids, f.pred_ids[keep], d[:, keep],
                       f.pred_scores[keep] if score_threshold is None else None)
        c = acc.counts
        total.num_objects += c.num_objects
        total.num_matches += c.num_matches
        total.num_switches += c.num_switches
        total.num_false_positives += c.num_false_positives
        total.num_misses += c.num_misses
        total.distance_sum_m += c.distance_sum_m
        total.match_scores.extend(c.match_scores)
    return total


def recall_thresholds(tp_scores: Sequence[float], num_gt: int, num_thresholds: int = 40,
                      min_recall: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Score thresholds for recall levels linspace(min_recall, 1), NaN where not reached.

    Returns (thresholds, recalls), both (num_thresholds,), ordered from the highest recall level
    (lowest threshold) down, as the devkit's ``compute_thresholds``.
    """
    rec_interp = np.linspace(min_recall, 1, num_thresholds).round(12)
    if len(tp_scores) == 0:
        return np.full(num_thresholds, np.nan), rec_interp[::-1].copy()
    scores = np.sort(np.asarray(tp_scores, dtype=np.float64))[::-1]
    rec = np.arange(1, len(scores) + 1) / num_gt
    thresholds = np.interp(rec_interp, rec, scores, right=0)
    thresholds[rec_interp > rec.max()] = np.nan
    return thresholds[::-1].copy(), rec_interp[::-1].copy()


@dataclass(frozen=True)
class TrackingResult:
    """Tracking metrics of one class (NaN where undefined, e.g. no GT box).

    Attributes:
        amota, amotp: averages over the recall levels (worst values filled in).
        ids, mota, motp, recall, num_fp, num_fn: at the best-MOTA threshold.
        motar_per_level: (num_thresholds,) MOTAR per recall level, highest recall first (NaN unreached).
    """

    amota: float
    amotp: float
    ids: float
    mota: float
    motp: float
    recall: float
    num_fp: float
    num_fn: float
    motar_per_level: np.ndarray


def tracking_metrics(scenes: Sequence[Sequence[TrackingFrame]], dist_th_m: float = 2.0,
                     num_thresholds: int = 40, min_recall: float = 0.1,
                     worst_amota: float = 0.0, worst_amotp_m: float = 2.0) -> TrackingResult:
    """AMOTA, AMOTP and the CLEAR-MOT figures of one class; frames already score-averaged/interpolated."""
    nan = float("nan")
    num_gt = sum(len(f.gt_ids) for frames in scenes for f in frames)
    if num_gt == 0:
        return TrackingResult(nan, nan, nan, nan, nan, nan, nan, nan, np.full(num_thresholds, nan))
    distances = [[_distances(f, dist_th_m) for f in frames] for frames in scenes]
    base = accumulate(scenes, dist_th_m, None, distances)
    thresholds, _ = recall_thresholds(base.match_scores, num_gt, num_thresholds, min_recall)
    per_threshold: dict[float, MotCounts] = {}
    for t in thresholds:
        if not np.isnan(t) and float(t) not in per_threshold:
            per_threshold[float(t)] = accumulate(scenes, dist_th_m, float(t), distances)
    motar = np.array([per_threshold[float(t)].motar if not np.isnan(t) else nan for t in thresholds])
    motp = np.array([per_threshold[float(t)].motp if not np.isnan(t) else nan for t in thresholds])
    mota = np.array([per_threshold[float(t)].mota if not np.isnan(t) else nan for t in thresholds])
    amota = float(np.mean(np.where(np.isnan(motar), worst_amota, motar)))
    amotp = float(np.mean(np.where(np.isnan(motp), worst_amotp_m, motp)))
    if np.all(np.isnan(mota)):
        best = None
    else:
        best = per_threshold[float(thresholds[int(np.nanargmax(mota))])]
    pick = (lambda v: nan) if best is None else (lambda v: float(v))
    return TrackingResult(
        amota=amota, amotp=amotp,
        ids=pick(best.num_switches if best else 0), mota=pick(best.mota if best else 0),
        motp=pick(best.motp if best else 0), recall=pick(best.recall if best else 0),
        num_fp=pick(best.num_false_positives if best else 0), num_fn=pick(best.num_misses if best else 0),
        motar_per_level=motar)


def average_track_scores(frames: Sequence[TrackingFrame]) -> list[TrackingFrame]:
    """Replace each predicted box's score by the mean score of its track over the scene."""
    sums: dict = {}
    for f in frames:
        for tid, s in zip(f.pred_ids, f.pred_scores):
            tot, n = sums.get(tid, (0.0, 0))
            sums[tid] = (tot + float(s), n + 1)
    return [replace(f, pred_scores=np.array([sums[t][0] / sums[t][1] for t in f.pred_ids], dtype=np.float64))
            for f in frames]


def _interpolate(ids_per_frame: list[np.ndarray], xy_per_frame: list[np.ndarray], times: np.ndarray,
                 extra: list[np.ndarray] | None) -> tuple[list, list, list | None]:
    """Fill each track's skipped frames between its first and last appearance by linear interpolation."""
    seen: dict = {}
    for k, ids in enumerate(ids_per_frame):
        for n, tid in enumerate(ids):
            seen.setdefault(tid, []).append((k, n))
    add_ids = [[] for _ in ids_per_frame]
    add_xy = [[] for _ in ids_per_frame]
    add_extra = [[] for _ in ids_per_frame]
    for tid, occ in seen.items():
        for (k0, n0), (k1, n1) in zip(occ[:-1], occ[1:]):
            for k in range(k0 + 1, k1):
                # The devkit weights the *right* box by (t1 - t) / (t1 - t0), which is the left box's
                # natural weight; kept as is so that AMOTA agrees (same result for a one-frame gap).
                r = (times[k1] - times[k]) / (times[k1] - times[k0])
                add_ids[k].append(tid)
                add_xy[k].append((1 - r) * xy_per_frame[k0][n0] + r * xy_per_frame[k1][n1])
                if extra is not None:
                    add_extra[k].append((1 - r) * extra[k0][n0] + r * extra[k1][n1])
    out_ids = [np.concatenate([ids, np.asarray(a, dtype=object)]) for ids, a in zip(ids_per_frame, add_ids)]
    out_xy = [np.concatenate([xy, np.asarray(a, dtype=np.float64).reshape(-1, 2)])
              for xy, a in zip(xy_per_frame, add_xy)]
    out_extra = None if extra is None else [np.concatenate([e, np.asarray(a, dtype=np.float64)])
                                            for e, a in zip(extra, add_extra)]
    return out_ids, out_xy, out_extra


def interpolate_tracks(frames: Sequence[TrackingFrame], timestamps_us: Sequence[int]) -> list[TrackingFrame]:
    """Interpolate GT and predicted tracks over the frames of one scene they skip (devkit loaders)."""
    times = np.asarray(timestamps_us, dtype=np.float64)
    gt_ids, gt_xy, _ = _interpolate([f.gt_ids for f in frames], [f.gt_xy for f in frames], times, None)
    p_ids, p_xy, p_s = _interpolate([f.pred_ids for f in frames], [f.pred_xy for f in frames], times,
                                    [f.pred_scores for f in frames])
    return [TrackingFrame(gt_ids[k], gt_xy[k], p_ids[k], p_xy[k], p_s[k]) for k in range(len(frames))]


#: track-age bins [keyframes] of ``on_agent_by_track_age``: (first, last) inclusive
TRACK_AGE_BINS: tuple[tuple[int, int | None], ...] = ((0, 0), (1, 2), (3, 9), (10, None))


def on_agent_by_track_age(scenes: Sequence[Sequence[TrackingFrame]], within_m: float = 2.0,
                          bins: tuple[tuple[int, int | None], ...] = TRACK_AGE_BINS) -> dict[str, dict]:
    """How well predicted boxes stay on agents as their tracks age (a drift diagnostic, not a devkit metric).

    A box's track age is the number of keyframes since its track id first appeared in the scene
    (0 in the id's first frame). Per bin: ``boxes``, the number of predicted boxes of that age, and
    ``on_agent``, the fraction of them within ``within_m`` of any GT centre of the frame (nan for an
    empty bin). Run it on the frames before ``interpolate_tracks`` (interpolated boxes are not reported).

    Returns:
        {"0": {"boxes": n, "on_agent": f}, "1-2": ..., "3-9": ..., "10+": ...} for the default bins.
    """
    near: dict[int, list[bool]] = {}
    for frames in scenes:
        first_seen: dict = {}
        for k, f in enumerate(frames):
            d = np.linalg.norm(f.pred_xy[:, None] - f.gt_xy[None], axis=2)  # (P, G)
            on = d.min(axis=1) <= within_m if f.gt_xy.shape[0] else np.zeros(len(f.pred_ids), dtype=bool)
            for tid, hit in zip(f.pred_ids, on):
                age = k - first_seen.setdefault(tid, k)
                near.setdefault(age, []).append(bool(hit))
    table = {}
    for lo, hi in bins:
        label = str(lo) if hi == lo else (f"{lo}+" if hi is None else f"{lo}-{hi}")
        hits = [h for age, hs in near.items() if age >= lo and (hi is None or age <= hi) for h in hs]
        table[label] = {"boxes": len(hits), "on_agent": float(np.mean(hits)) if hits else float("nan")}
    return table
