"""nuScenes-style detection mAP on centre distance (nuscenes.eval.detection.algo, re-written in numpy).

For one class and one distance threshold d (0.5, 1, 2, 4 m):
  1. all predictions of the class, over all samples, sorted by score, highest first; equal scores
     keep the devkit's order (``sorted((score, index))[::-1]``: the later prediction first);
  2. greedily, each prediction takes the nearest GT box of its sample not yet taken (ties: the
     first GT box); it is a true positive when that distance is < d (strictly), else a false positive;
  3. precision = cumTP / (cumTP + cumFP), recall = cumTP / N_GT, linearly interpolated at 101 recall
     points 0, 0.01, .., 1 (0 beyond the highest recall reached; no monotone envelope, like the devkit);
  4. AP = mean over recall points > min_recall (0.1) of max(precision - min_precision, 0),
     divided by (1 - min_precision) (``calc_ap`` with min_recall = min_precision = 0.1).

mAP is the mean of AP over thresholds and classes. A class with no GT box, or no true positive at a
threshold, has AP 0 there (the devkit's ``DetectionMetricData.no_predictions``).

True-positive errors (``true_positive_errors``; the devkit's ``accumulate`` + ``calc_tp`` at its
``dist_th_tp`` of 2 m), over the matches of the same greedy matching:
  ATE  centre distance in the ground plane [m];
  ASE  1 - IoU of the two boxes aligned on centre and yaw (only the sizes differ);
  AOE  |yaw difference| wrapped to [0, pi] [rad];
  AVE  |velocity difference| in the ground plane [m/s].
Each is the running mean over the score-ordered matches, read at the recall points 0.11 .. the highest
recall reached (through the confidence at each recall point, as the devkit interpolates it) and
averaged there; 1.0 when no match or that recall is never above 0.1.

Centre distance is in the ground plane (x, y), like the devkit's ``center_distance``.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

DIST_THRESHOLDS_M: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
NUM_RECALL_POINTS = 101
TP_THRESHOLD_M = 2.0  # the devkit's dist_th_tp
TP_ERRORS: tuple[str, ...] = ("ATE", "ASE", "AOE", "AVE")


@dataclass(frozen=True)
class BoxAttributes:
    """What the true-positive errors compare beyond the centre, for the boxes of one sample.

    Attributes:
        size_wlh: (N, 3) width, length, height [m], all > 0.
        yaw: (N,) [rad] about +z.
        velocity: (N, 2) [m/s] (NaN: unknown, left out of AVE like the devkit's NaN velocities).
    """

    size_wlh: np.ndarray
    yaw: np.ndarray
    velocity: np.ndarray


@dataclass(frozen=True)
class DetectionSample:
    """Boxes of one class in one sample (x, y in a common frame, metres).

    Attributes:
        pred_xy: (P, 2) predicted centres.
        pred_scores: (P,) detection scores.
        gt_xy: (G, 2) ground-truth centres.
        pred_attr / gt_attr: sizes, yaws and velocities of the same boxes, for the true-positive
            errors (None: AP only).
    """

    pred_xy: np.ndarray
    pred_scores: np.ndarray
    gt_xy: np.ndarray
    pred_attr: BoxAttributes | None = None
    gt_attr: BoxAttributes | None = None


def match_greedy(samples: Sequence[DetectionSample], dist_th_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy score-ordered matching over all samples.

    Returns:
        (is_tp, scores): (N,) bool and (N,) float for every prediction, in processing order.
    """
    is_tp, scores, _ = _match(samples, dist_th_m)
    return is_tp, scores


def _match(samples: Sequence[DetectionSample], dist_th_m: float) -> tuple[np.ndarray, np.ndarray, list]:
    """``match_greedy`` plus, per true positive in processing order, (sample, prediction, GT) indices."""
    scores_all, sample_of, local = [], [], []
    for s_idx, s in enumerate(samples):
        n = len(np.asarray(s.pred_scores).reshape(-1))
        scores_all.append(np.asarray(s.pred_scores, dtype=np.float64).reshape(-1))
        sample_of.append(np.full(n, s_idx))
        local.append(np.arange(n))
    if not scores_all or sum(len(x) for x in scores_all) == 0:
        return np.zeros(0, bool), np.zeros(0), []
    scores = np.concatenate(scores_all)
    sample_of_pred = np.concatenate(sample_of)
    local_idx = np.concatenate(local)
    # Descending by (score, global index): the devkit's sorted((v, i))[::-1].
    order = np.lexsort((np.arange(len(scores)), scores))[::-1]
    taken = [np.zeros(len(np.asarray(s.gt_xy).reshape(-1, 2)), bool) for s in samples]
    gts = [np.asarray(s.gt_xy, dtype=np.float64).reshape(-1, 2) for s in samples]
    preds = [np.asarray(s.pred_xy, dtype=np.float64).reshape(-1, 2) for s in samples]
    is_tp = np.zeros(len(order), bool)
    pairs = []
    for rank, p in enumerate(order):
        s_idx = sample_of_pred[p]
        free = ~taken[s_idx]
        if not free.any():
            continue
        d = np.linalg.norm(gts[s_idx] - preds[s_idx][local_idx[p]], axis=1)
        d[~free] = np.inf
        g = int(np.argmin(d))  # first minimum, like the devkit's strict `<` scan
        if d[g] < dist_th_m:
            taken[s_idx][g] = True
            is_tp[rank] = True
            pairs.append((s_idx, local_idx[p], g))
    return is_tp, scores[order], pairs


def interpolated_precision(is_tp: np.ndarray, num_gt: int) -> np.ndarray:
    """(101,) precision at recall 0, 0.01, .., 1 from score-ordered TP flags (zeros if no TP)."""
    if num_gt == 0 or not np.any(is_tp):
        return np.zeros(NUM_RECALL_POINTS)
    tp = np.cumsum(is_tp).astype(np.float64)
    fp = np.cumsum(~is_tp).astype(np.float64)
    prec = tp / (tp + fp)
    rec = tp / float(num_gt)
    return np.interp(np.linspace(0, 1, NUM_RECALL_POINTS), rec, prec, right=0)


def calc_ap(precision: np.ndarray, min_recall: float = 0.1, min_precision: float = 0.1) -> float:
    """AP from the (101,) interpolated precision, as nuScenes' ``calc_ap``."""
    prec = np.copy(np.asarray(precision, dtype=np.float64))
    prec = prec[round(100 * min_recall) + 1:]  # +1 excludes the min-recall bin itself
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def average_precision(samples: Sequence[DetectionSample], dist_th_m: float,
                      min_recall: float = 0.1, min_precision: float = 0.1) -> float:
    """AP of one class at one centre-distance threshold [m]."""
    num_gt = int(sum(len(np.asarray(s.gt_xy).reshape(-1, 2)) for s in samples))
    is_tp, _ = match_greedy(samples, dist_th_m)
    return calc_ap(interpolated_precision(is_tp, num_gt), min_recall, min_precision)


def mean_average_precision(samples_by_class: dict[str, Sequence[DetectionSample]],
                           dist_thresholds_m: Sequence[float] = DIST_THRESHOLDS_M) -> dict[str, object]:
    """mAP over classes and thresholds.

    Returns:
        {"mAP": float, "AP": {class: float (mean over thresholds)},
         "AP_by_threshold": {class: {"0.5": ap, ...}}}
    """
    ap, by_th = {}, {}
    for name, samples in samples_by_class.items():
        by_th[name] = {f"{d:g}": average_precision(samples, d) for d in dist_thresholds_m}
        ap[name] = float(np.mean(list(by_th[name].values())))
    return {"mAP": float(np.mean(list(ap.values()))) if ap else float("nan"), "AP": ap,
            "AP_by_threshold": by_th}


def quaternion_yaws(q_wxyz: np.ndarray) -> np.ndarray:
    """(N,) yaw [rad] of (N, 4) quaternions (w, x, y, z): the heading of the rotated +x axis, as the
    devkit's ``quaternion_yaw`` (normalised first); ``vip3d.data.geometry.quat_yaw`` for many at once,
    torch-free like the rest of the metrics."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1, 4)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def aligned_iou(size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """(N,) IoU of boxes of sizes (N, 3) and (N, 3) with the same centre and yaw (the devkit's ``scale_iou``)."""
    a, b = np.asarray(size_a, dtype=np.float64), np.asarray(size_b, dtype=np.float64)
    inter = np.prod(np.minimum(a, b), axis=-1)
    return inter / (np.prod(a, axis=-1) + np.prod(b, axis=-1) - inter)


def yaw_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| wrapped to [0, pi] [rad] (``vip3d.data.geometry.wrap_angle``'s wrap, here so that the
    metrics import no torch: vip3d.data's package imports it)."""
    d = (np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi
    return np.abs(d)


def _cummean(x: np.ndarray) -> np.ndarray:
    """Running mean that skips NaN (0 until the first number), as the devkit's ``cummean``."""
    sums, counts = np.nancumsum(x), np.cumsum(~np.isnan(x))
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def true_positive_errors(samples: Sequence[DetectionSample], dist_th_m: float = TP_THRESHOLD_M,
                         min_recall: float = 0.1) -> dict[str, float]:
    """ATE, ASE, AOE, AVE of one class (see the module docstring); every sample needs its attributes."""
    if any(s.pred_attr is None or s.gt_attr is None for s in samples):
        raise ValueError("true_positive_errors needs pred_attr and gt_attr on every DetectionSample")
    num_gt = int(sum(len(np.asarray(s.gt_xy).reshape(-1, 2)) for s in samples))
    is_tp, scores, pairs = _match(samples, dist_th_m)
    if num_gt == 0 or not pairs:
        return {name: 1.0 for name in TP_ERRORS}
    errors = {name: [] for name in TP_ERRORS}
    for s_idx, p, g in pairs:
        s = samples[s_idx]
        pa, ga = s.pred_attr, s.gt_attr
        errors["ATE"].append(np.linalg.norm(np.asarray(s.pred_xy, np.float64).reshape(-1, 2)[p]
                                            - np.asarray(s.gt_xy, np.float64).reshape(-1, 2)[g]))
        errors["ASE"].append(1.0 - aligned_iou(pa.size_wlh[p], ga.size_wlh[g]))
        errors["AOE"].append(yaw_error(pa.yaw[p], ga.yaw[g]))
        errors["AVE"].append(np.linalg.norm(np.asarray(pa.velocity[p], np.float64) - ga.velocity[g]))
    tp = np.cumsum(is_tp).astype(np.float64)
    recall = tp / float(num_gt)
    grid = np.linspace(0, 1, NUM_RECALL_POINTS)
    conf = np.interp(grid, recall, scores, right=0)  # the confidence at each recall point
    match_conf = scores[is_tp]
    nonzero = np.flatnonzero(conf)
    first, last = round(100 * min_recall) + 1, (nonzero[-1] if len(nonzero) else 0)
    if last < first:
        return {name: 1.0 for name in TP_ERRORS}
    out = {}
    for name, values in errors.items():
        running = _cummean(np.asarray(values, dtype=np.float64))
        at_recall = np.interp(conf[::-1], match_conf[::-1], running[::-1])[::-1]
        out[name] = float(np.mean(at_recall[first:last + 1]))
    return out
