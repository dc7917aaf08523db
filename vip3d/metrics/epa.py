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

    def decomposition(self, fp_penalty: float = 0.5) -> dict:
        """EPA = match x hit - FP penalty: "match", the matched share of the GT agents with a full
        future (detection and tracking); "hit", of those, the share whose best mode ends within the hit
        threshold (1 - MR: the trajectories); "FP penalty", alpha x unmatched predictions / all GT
        agents with a full future. NaN where undefined."""
        nan = float("nan")
        return {"match": self.fde_count / self.num_gt if self.num_gt else nan,
                "hit": self.num_hit / self.fde_count if self.fde_count else nan,
                "FP penalty": fp_penalty * self.num_fp / self.num_gt_all if self.num_gt_all else nan}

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
    frame = FrameMatch.build(pred_xy, pred_trajs, gt_xy, gt_future, gt_future_valid, config)
    return frame.counts(config, frame.gt_mask(gt_selected, "gt_selected"))


def epa_frame_by_range(pred_xy: np.ndarray, pred_trajs: np.ndarray, gt_xy: np.ndarray, gt_future: np.ndarray,
                       gt_future_valid: np.ndarray, centre_xy: np.ndarray, edges_m: tuple[float, ...],
                       config: EPAConfig = EPAConfig(), gt_selected: np.ndarray | None = None) -> list[EPACounts]:
    """EPA counts of one frame and one agent type per range band [edges_m[i], edges_m[i + 1]) from
    ``centre_xy`` (the ego): matching over all agents as in ``epa_frame``, then each GT agent counts in
    the band of its own distance and each unmatched prediction in the band of its own, and the FP
    penalty is normalised by the band's GT agents. The bands' counts sum to ``epa_frame``'s."""
    frame = FrameMatch.build(pred_xy, pred_trajs, gt_xy, gt_future, gt_future_valid, config)
    return frame.range_bands(centre_xy, edges_m, config, frame.gt_mask(gt_selected, "gt_selected"))


def epa_frame_by_motion(pred_xy: np.ndarray, pred_trajs: np.ndarray, gt_xy: np.ndarray, gt_future: np.ndarray,
                        gt_future_valid: np.ndarray, edges_m: tuple[float, ...], config: EPAConfig = EPAConfig(),
                        gt_selected: np.ndarray | None = None) -> list[EPACounts]:
    """EPA counts of one frame and one agent type per band [edges_m[i], edges_m[i + 1]) of how far each
    GT agent with a full future moves over the horizon (its last future position from its current one):
    matching over all agents as in ``epa_frame``, then match and hit of each band's GT agents. An
    unmatched prediction has no GT motion, so no band counts false positives (num_fp and num_pred 0)."""
    frame = FrameMatch.build(pred_xy, pred_trajs, gt_xy, gt_future, gt_future_valid, config)
    return frame.motion_bands(gt_future, edges_m, config, frame.gt_mask(gt_selected, "gt_selected"))


@dataclass(frozen=True)
class FrameMatch:
    """One frame's matching of predicted to GT agents and each matched agent's displacement errors.

    Attributes:
        pred_xy: (P, 2) predicted agents' current positions; gt_xy: (G, 2) the GT agents'.
        matched: (G,) index of the prediction matched to each GT agent, -1 when unmatched.
        pred_matched: (P,) whether each prediction is matched to a GT agent.
        full: (G,) GT agents with a full annotated future.
        scorable: (G,) GT agents with at least one annotated future step.
        ade / fde: (G,) minADE / minFDE [m] of matched agents (fde only with a full future), NaN elsewhere.
    """

    pred_xy: np.ndarray
    gt_xy: np.ndarray
    matched: np.ndarray
    pred_matched: np.ndarray
    full: np.ndarray
    scorable: np.ndarray
    ade: np.ndarray
    fde: np.ndarray

    @classmethod
    def build(cls, pred_xy, pred_trajs, gt_xy, gt_future, gt_future_valid, config: EPAConfig) -> FrameMatch:
        pred_xy = np.asarray(pred_xy, dtype=np.float64).reshape(-1, 2)
        gt_xy = np.asarray(gt_xy, dtype=np.float64).reshape(-1, 2)
        valid = np.asarray(gt_future_valid, dtype=bool)
        if valid.ndim != 2 or len(valid) != len(gt_xy):
            raise ValueError(f"gt_future_valid must be (G, T) with G = {len(gt_xy)}, got {valid.shape}")
        full, scorable = full_future(valid), valid.any(axis=1)
        matched = match_agents(pred_xy, gt_xy, config.match_threshold_m)
        ade, fde = np.full(len(gt_xy), np.nan), np.full(len(gt_xy), np.nan)
        g = np.flatnonzero((matched >= 0) & scorable)
        if len(g):
            trajs = np.asarray(pred_trajs, dtype=np.float64)[matched[g]]  # (n, K, T, 2)
            gt_f = np.asarray(gt_future, dtype=np.float64)[g]
            ade[g] = min_ade_k(trajs, gt_f, valid[g])
            with_full = full[g]
            if with_full.any():
                fde[g[with_full]] = min_fde_k(trajs[with_full], gt_f[with_full], valid[g][with_full])
        pred_matched = np.zeros(len(pred_xy), bool)
        pred_matched[matched[matched >= 0]] = True
        return cls(pred_xy, gt_xy, matched, pred_matched, full, scorable, ade, fde)

    def gt_mask(self, mask: np.ndarray | None, name: str) -> np.ndarray:
        """(G,) bool of ``mask`` (every GT agent when None); ValueError on a wrong shape."""
        if mask is None:
            return np.ones(len(self.gt_xy), bool)
        mask = np.asarray(mask, bool)
        if mask.shape != (len(self.gt_xy),):
            raise ValueError(f"{name} must be (G,) = ({len(self.gt_xy)},), got {mask.shape}")
        return mask

    def range_bands(self, centre_xy: np.ndarray, edges_m: tuple[float, ...], config: EPAConfig,
                    selected: np.ndarray) -> list[EPACounts]:
        """``epa_frame_by_range``'s counts: each GT agent and each unmatched prediction in the band of its
        own distance from ``centre_xy``, the FP penalty over the band's GT agents."""
        centre = np.asarray(centre_xy, dtype=np.float64)[:2]
        gt_r, pred_r = np.linalg.norm(self.gt_xy - centre, axis=1), np.linalg.norm(self.pred_xy - centre, axis=1)
        out = []
        for lo, hi in zip(edges_m[:-1], edges_m[1:], strict=True):
            gt_in, pred_in = (gt_r >= lo) & (gt_r < hi), (pred_r >= lo) & (pred_r < hi)
            out.append(self.counts(config, selected & gt_in, gt_in, pred_in))
        return out

    def motion_bands(self, gt_future: np.ndarray, edges_m: tuple[float, ...], config: EPAConfig,
                     selected: np.ndarray) -> list[EPACounts]:
        """``epa_frame_by_motion``'s counts: the full-future GT agents by how far they move over the
        horizon, no predictions."""
        moved = np.full(len(self.gt_xy), np.nan)
        if self.full.any():
            last = np.asarray(gt_future, dtype=np.float64).reshape(len(self.gt_xy), -1, 2)[self.full, -1]
            moved[self.full] = np.linalg.norm(last - self.gt_xy[self.full], axis=1)
        none = np.zeros(len(self.pred_xy), bool)
        out = []
        for lo, hi in zip(edges_m[:-1], edges_m[1:], strict=True):
            band = self.full & (moved >= lo) & (moved < hi)
            out.append(self.counts(config, selected & band, band, none))
        return out

    def counts(self, config: EPAConfig, selected: np.ndarray, normalise: np.ndarray | None = None,
               preds: np.ndarray | None = None) -> EPACounts:
        """The counts of the ``selected`` GT agents, the FP penalty over the unmatched ones of ``preds``
        (every prediction when None) normalised by the full-future agents of ``normalise`` (all)."""
        normalise = np.ones(len(self.gt_xy), bool) if normalise is None else normalise
        preds = np.ones(len(self.pred_xy), bool) if preds is None else preds
        scored = (self.matched >= 0) & selected & self.scorable
        with_full = scored & self.full
        fde = self.fde[with_full]
        num_hit = int((fde <= config.hit_threshold_m).sum())
        return EPACounts(num_gt=int((self.full & selected).sum()), num_gt_all=int((self.full & normalise).sum()),
                         num_hit=num_hit, num_fp=int((preds & ~self.pred_matched).sum()), num_pred=int(preds.sum()),
                         ade_sum=float(self.ade[scored].sum()), ade_count=int(scored.sum()),
                         ade_full_sum=float(self.ade[with_full].sum()), fde_sum=float(fde.sum()),
                         fde_count=int(with_full.sum()), miss_count=int(with_full.sum()) - num_hit)


def mean_over_types(values: dict[str, float]) -> float:
    """Average of per-type values, ignoring types where the value is NaN (no GT of that type)."""
    finite = [v for v in values.values() if not np.isnan(v)]
    return float(np.mean(finite)) if finite else float("nan")
