"""End-to-end Prediction Accuracy (EPA), ViP3D Sec. 4.1, with minADE/minFDE/MR on the matched agents.

For one agent type c, at one frame (the current time step of a sample):

    C(s, s_hat) = ||s_0 - s_hat_0||  if <= tau (2.0 m), else inf          (current positions)
    bipartite (Hungarian) matching of predicted to GT agents on C
    N_FP  = |S_hat| - |S_hat_match|                  every unmatched predicted agent
    hit   = matched and minFDE(s_hat, s) <= tau      minFDE over the K modes at the final step
    EPA_c = (N_hit - alpha * N_FP) / N_GT,  alpha = 0.5

Each count is summed over all frames of all scenes before the division; EPA is then averaged over
the agent types. The paper evaluates "at every step except for steps that do not have enough future
frames": the caller drops those frames (``vip3d/evaluate.py``).

GT agents without a full future (they leave the annotations before the horizon) are handled as in
the reference implementation of this metric (ViP3D's / VAD's ``compute_motion_metric_vip3d``):
they take part in the matching, so a prediction of such an agent is not a false positive, but they
are not counted in N_GT and cannot be hits (their final position is unknown). minADE is averaged over
matched agents with at least one valid future step (over those steps); minFDE and MR over matched
agents with a full future. Predicted agents of another type never match (the caller splits by type).

Subsets (``gt_selected``, e.g. agents whose intent is ambiguous from motion): matching is still done
against all GT agents, N_GT, hits and the displacement errors count only the selected agents, and the
false-positive penalty keeps its overall rate: EPA_sub = N_hit,sub / N_GT,sub - alpha * N_FP / N_GT.
Without a subset this is exactly the formula above.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from vip3d.metrics.assignment import match_with_gating
from vip3d.metrics.prediction import full_future, min_ade_k, min_fde_k


@dataclass(frozen=True)
class EPAConfig:
    """Thresholds of EPA.

    Attributes:
        match_threshold_m: tau for matching on current position [m] (inclusive, the paper's <=).
        hit_threshold_m: a matched agent is a hit when minFDE <= this [m]; also the MR threshold.
        fp_penalty: alpha, the weight of a false positive.
    """

    match_threshold_m: float = 2.0
    hit_threshold_m: float = 2.0
    fp_penalty: float = 0.5

    def __post_init__(self) -> None:
        if self.match_threshold_m <= 0 or self.hit_threshold_m <= 0 or self.fp_penalty < 0:
            raise ValueError(f"EPAConfig: thresholds must be > 0 and fp_penalty >= 0, got {self}")


@dataclass(frozen=True)
class EPACounts:
    """Sums over frames for one agent type; add two with ``+``.

    Attributes:
        num_gt: GT agents with a full future in the (selected) set: the paper's N_GT.
        num_gt_all: GT agents with a full future, all of them (normalises the FP penalty).
        num_hit: selected full-future GT agents matched by a prediction with minFDE <= threshold.
        num_fp: predicted agents matched to no GT agent.
        num_pred: predicted agents.
        ade_sum / ade_count: minADE [m] summed over matched selected agents with a valid step.
        ade_full_sum: minADE [m] summed over matched selected agents with a full future (the minFDE
            population, fde_count of them): a minADE comparable with minFDE.
        fde_sum / fde_count: minFDE [m] summed over matched selected agents with a full future.
        miss_count: of those, agents with minFDE > threshold.
    """

    num_gt: int = 0
    num_gt_all: int = 0
    num_hit: int = 0
    num_fp: int = 0
    num_pred: int = 0
    ade_sum: float = 0.0
    ade_count: int = 0
    ade_full_sum: float = 0.0
    fde_sum: float = 0.0
    fde_count: int = 0
    miss_count: int = 0

    def __add__(self, other: EPACounts) -> EPACounts:
        return EPACounts(**{f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self)})

    def epa(self, fp_penalty: float = 0.5) -> float:
        """EPA (see module docstring); NaN when there is no GT agent with a full future."""
        if self.num_gt == 0:
            return float("nan")
        return self.num_hit / self.num_gt - fp_penalty * self.num_fp / self.num_gt_all

    @property
    def min_ade(self) -> float:
        """Mean minADE [m] of matched agents; NaN when none."""
        return self.ade_sum / self.ade_count if self.ade_count else float("nan")

    @property
    def min_ade_full(self) -> float:
        """Mean minADE [m] of matched full-future agents (minFDE's population); NaN when none."""
        return self.ade_full_sum / self.fde_count if self.fde_count else float("nan")

    @property
    def min_fde(self) -> float:
        """Mean minFDE [m] of matched full-future agents; NaN when none."""
        return self.fde_sum / self.fde_count if self.fde_count else float("nan")

    @property
    def miss_rate(self) -> float:
        """Share of matched full-future agents with minFDE > threshold; NaN when none."""
        return self.miss_count / self.fde_count if self.fde_count else float("nan")


def match_agents(pred_xy: np.ndarray, gt_xy: np.ndarray, threshold_m: float = 2.0) -> np.ndarray:
    """(G,) index of the predicted agent matched to each GT agent, -1 when unmatched.

    Args:
        pred_xy: (P, 2) current positions of the predicted agents [m].
        gt_xy: (G, 2) current positions of the GT agents [m], same frame.
        threshold_m: pairs farther apart than this (strictly) may not match.
    """
    pred_xy = np.asarray(pred_xy, dtype=np.float64).reshape(-1, 2)
    gt_xy = np.asarray(gt_xy, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(gt_xy), -1, dtype=np.int64)
    if len(pred_xy) == 0 or len(gt_xy) == 0:
        return out
    dist = np.linalg.norm(gt_xy[:, None] - pred_xy[None], axis=-1)  # (G, P)
    dist[dist > threshold_m] = np.inf
    rows, cols = match_with_gating(dist)
    out[rows] = cols
    return out


def epa_frame(pred_xy: np.ndarray, pred_trajs: np.ndarray, gt_xy: np.ndarray, gt_future: np.ndarray,
              gt_future_valid: np.ndarray, config: EPAConfig = EPAConfig(),
              gt_selected: np.ndarray | None = None) -> EPACounts:
    """EPA counts of one frame and one agent type.

    Args:
        pred_xy: (P, 2) current positions of the predicted agents [m].
        pred_trajs: (P, K, T, 2) their K future trajectories, absolute positions in the same frame.
        gt_xy: (G, 2) current positions of the GT agents.
        gt_future: (G, T, 2) their future positions (absolute).
        gt_future_valid: (G, T) bool, False where the agent is not annotated.
        config: thresholds and alpha.
        gt_selected: (G,) bool subset to score (all agents when None).
    """
    pred_xy = np.asarray(pred_xy, dtype=np.float64).reshape(-1, 2)
    gt_xy = np.asarray(gt_xy, dtype=np.float64).reshape(-1, 2)
    gt_future_valid = np.asarray(gt_future_valid, dtype=bool)
    if gt_future_valid.ndim != 2 or len(gt_future_valid) != len(gt_xy):
        raise ValueError(f"gt_future_valid must be (G, T) with G = {len(gt_xy)}, got {gt_future_valid.shape}")
    selected = np.ones(len(gt_xy), bool) if gt_selected is None else np.asarray(gt_selected, bool)
    if selected.shape != (len(gt_xy),):
        raise ValueError(f"gt_selected must be (G,) = ({len(gt_xy)},), got {selected.shape}")
    full = full_future(gt_future_valid)
    matched = match_agents(pred_xy, gt_xy, config.match_threshold_m)
    num_fp = len(pred_xy) - int((matched >= 0).sum())
    scored = (matched >= 0) & selected & gt_future_valid.any(axis=1)
    ade_sum = ade_full_sum = fde_sum = 0.0
    ade_count = fde_count = num_hit = miss_count = 0
    if scored.any():
        g = np.flatnonzero(scored)
        trajs = np.asarray(pred_trajs, dtype=np.float64)[matched[g]]  # (n, K, T, 2)
        gt_f = np.asarray(gt_future, dtype=np.float64)[g]
        valid = gt_future_valid[g]
        ade = min_ade_k(trajs, gt_f, valid)
        ade_sum, ade_count = float(ade.sum()), len(g)
        with_full = full[g]
        if with_full.any():
            fde = min_fde_k(trajs[with_full], gt_f[with_full], valid[with_full])
            fde_sum, fde_count = float(fde.sum()), int(with_full.sum())
            ade_full_sum = float(ade[with_full].sum())
            num_hit = int((fde <= config.hit_threshold_m).sum())
            miss_count = fde_count - num_hit
    return EPACounts(num_gt=int((full & selected).sum()), num_gt_all=int(full.sum()), num_hit=num_hit,
                     num_fp=num_fp, num_pred=len(pred_xy), ade_sum=ade_sum, ade_count=ade_count,
                     ade_full_sum=ade_full_sum, fde_sum=fde_sum, fde_count=fde_count, miss_count=miss_count)


def mean_over_types(values: dict[str, float]) -> float:
    """Average of per-type values, ignoring types where the value is NaN (no GT of that type)."""
    finite = [v for v in values.values() if not np.isnan(v)]
    return float(np.mean(finite)) if finite else float("nan")
