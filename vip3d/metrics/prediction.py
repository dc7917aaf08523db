"""Multi-modal trajectory errors: minADE_k, minFDE_k and miss rate, with valid masks for partial futures.

Shapes (N agents, K modes, T future steps, 2 = x, y in metres, any common frame):
    pred (N, K, T, 2), gt (N, T, 2), valid (N, T) bool, mode_scores (N, K) or None.

Partial futures: an agent that leaves the annotations before the horizon has ``valid`` False at the
missing steps. Displacements are averaged over the valid steps only, and the *final* displacement is
taken at the agent's last valid step. An agent with no valid step gets NaN. Callers that want the
paper's convention (minFDE and miss rate only on agents with a full future) pass
``full_future(valid)`` as the selection; ``vip3d/metrics/epa.py`` does so.

Top-k: with ``k`` and ``mode_scores`` given, only the k modes with the highest scores are used; among
equal scores the higher mode index comes first, as in the devkit (``np.flip(argsort(p))``). Without
them, all K modes.

Miss definitions (both with a 2.0 m threshold by default):
    "fde"          miss when minFDE > threshold: the definition behind the paper's MR (ViP3D's code
                   counts a hit when minFDE <= 2.0 m and a miss otherwise). The default.
    "max_distance" nuScenes prediction challenge: a mode misses when its largest displacement over
                   the valid steps is >= threshold; the agent misses when every one of its k modes
                   misses (nuscenes.eval.prediction.metrics.miss_rate_top_k).
"""
from __future__ import annotations

from typing import Literal

import numpy as np

MissDefinition = Literal["fde", "max_distance"]


def full_future(valid: np.ndarray) -> np.ndarray:
    """(N,) bool: agents whose every future step is valid; ``valid`` is (N, T)."""
    valid = np.asarray(valid, dtype=bool)
    return valid.all(axis=-1) if valid.shape[-1] > 0 else np.zeros(valid.shape[:-1], dtype=bool)


def _check(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None) -> tuple[np.ndarray, ...]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must be (N, K, T, 2), got {pred.shape}")
    if gt.shape != (pred.shape[0], pred.shape[2], 2):
        raise ValueError(f"gt must be (N, T, 2) = {(pred.shape[0], pred.shape[2], 2)}, got {gt.shape}")
    if valid is None:
        valid = np.ones(gt.shape[:2], dtype=bool)
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != gt.shape[:2]:
        raise ValueError(f"valid must be (N, T) = {gt.shape[:2]}, got {valid.shape}")
    return pred, gt, valid


def _select_modes(pred: np.ndarray, k: int | None, mode_scores: np.ndarray | None) -> np.ndarray:
    """(N, k, T, 2): the k best-scored modes of each agent (all K when k is None)."""
    if k is None:
        return pred
    n, num_modes = pred.shape[:2]
    if not 1 <= k <= num_modes:
        raise ValueError(f"k must be in 1..{num_modes}, got {k}")
    if mode_scores is None:
        raise ValueError("top-k selection needs mode_scores (N, K)")
    mode_scores = np.asarray(mode_scores, dtype=np.float64)
    if mode_scores.shape != (n, num_modes):
        raise ValueError(f"mode_scores must be (N, K) = {(n, num_modes)}, got {mode_scores.shape}")
    order = np.argsort(mode_scores, axis=1, kind="stable")[:, ::-1][:, :k]  # (N, k), best first
    return np.take_along_axis(pred, order[:, :, None, None], axis=1)


def displacements(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(N, K, T) Euclidean distance [m] between every mode and the ground truth at every step."""
    return np.linalg.norm(pred - gt[:, None], axis=-1)


def last_valid_index(valid: np.ndarray) -> np.ndarray:
    """(N,) index of each agent's last valid step; -1 where no step is valid. ``valid`` is (N, T)."""
    valid = np.asarray(valid, dtype=bool)
    t = valid.shape[1]
    idx = t - 1 - np.argmax(valid[:, ::-1], axis=1)
    return np.where(valid.any(axis=1), idx, -1)


def ade_per_mode(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """(N, K) average displacement [m] over each agent's valid steps; NaN without a valid step."""
    pred, gt, valid = _check(pred, gt, valid)
    d = displacements(pred, gt)  # (N, K, T)
    count = valid.sum(axis=1)  # (N,)
    total = np.where(valid[:, None], d, 0.0).sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count[:, None] > 0, total / count[:, None], np.nan)


def fde_per_mode(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """(N, K) displacement [m] at each agent's last valid step; NaN without a valid step."""
    pred, gt, valid = _check(pred, gt, valid)
    d = displacements(pred, gt)  # (N, K, T)
    last = last_valid_index(valid)
    out = np.take_along_axis(d, np.maximum(last, 0)[:, None, None], axis=2)[:, :, 0]
    return np.where(last[:, None] >= 0, out, np.nan)


def min_ade_k(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
              k: int | None = None, mode_scores: np.ndarray | None = None) -> np.ndarray:
    """(N,) minADE [m] over the (top-k) modes; NaN for agents without a valid step."""
    pred, gt, valid = _check(pred, gt, valid)
    ade = ade_per_mode(_select_modes(pred, k, mode_scores), gt, valid)
    return np.min(ade, axis=1) if ade.shape[1] else np.full(len(ade), np.nan)


def min_fde_k(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
              k: int | None = None, mode_scores: np.ndarray | None = None) -> np.ndarray:
    """(N,) minFDE [m] at the last valid step over the (top-k) modes; NaN without a valid step."""
    pred, gt, valid = _check(pred, gt, valid)
    fde = fde_per_mode(_select_modes(pred, k, mode_scores), gt, valid)
    return np.min(fde, axis=1) if fde.shape[1] else np.full(len(fde), np.nan)


def is_miss(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
            threshold_m: float = 2.0, definition: MissDefinition = "fde",
            k: int | None = None, mode_scores: np.ndarray | None = None) -> np.ndarray:
    """(N,) float: 1.0 miss, 0.0 hit, NaN for agents without a valid step (see module docstring)."""
    pred, gt, valid = _check(pred, gt, valid)
    has_any = valid.any(axis=1)
    if definition == "fde":
        miss = min_fde_k(pred, gt, valid, k, mode_scores) > threshold_m
    elif definition == "max_distance":
        d = displacements(_select_modes(pred, k, mode_scores), gt)  # (N, k, T)
        worst = np.where(valid[:, None], d, -np.inf).max(axis=2)  # (N, k)
        miss = (worst >= threshold_m).all(axis=1)
    else:
        raise ValueError(f"definition must be 'fde' or 'max_distance', got {definition!r}")
    return np.where(has_any, miss.astype(np.float64), np.nan)


def miss_rate(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
              threshold_m: float = 2.0, definition: MissDefinition = "fde",
              k: int | None = None, mode_scores: np.ndarray | None = None) -> float:
    """Share of agents (with at least one valid step) that miss; NaN when there is none."""
    miss = is_miss(pred, gt, valid, threshold_m, definition, k, mode_scores)
    miss = miss[~np.isnan(miss)]
    return float(miss.mean()) if miss.size else float("nan")
