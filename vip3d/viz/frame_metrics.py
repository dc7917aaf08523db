"""Per-keyframe figures for a recording's time-series plots (not the benchmark: `vip3d eval` is).

At each keyframe the predictions above a score threshold are matched greedily, highest score
first, to the nearest unmatched ground-truth agent of the same class within 2 m (the EPA radius);
minADE / minFDE are averaged over matched agents whose whole 12-step future is annotated.
"""
from __future__ import annotations

import numpy as np

from vip3d.viz.results import PredictedAgent
from vip3d.viz.scene import AgentView

MATCH_RADIUS_M = 2.0


def frame_metrics(
    agents: tuple[AgentView, ...], preds: list[PredictedAgent], score_threshold: float = 0.3
) -> dict[str, float]:
    """Counts and matched-agent minADE/minFDE [m] of one keyframe (NaN where nothing matched)."""
    gts = [a for a in agents if a.class_name in ("vehicle", "pedestrian")]
    kept = sorted((p for p in preds if p.score >= score_threshold), key=lambda p: -p.score)
    used = np.zeros(len(gts), dtype=bool)
    ades, fdes, matched = [], [], 0
    for p in kept:
        best, best_d = -1, MATCH_RADIUS_M
        for i, g in enumerate(gts):
            d = float(np.linalg.norm(g.translation[:2] - p.translation[:2]))
            if not used[i] and g.class_name == p.class_name and d <= best_d:
                best, best_d = i, d
        if best < 0:
            continue
        used[best] = True
        matched += 1
        g = gts[best]
        T = min(p.trajectories.shape[1] if len(p.trajectories) else 0, len(g.future_xy))
        if T == 0 or not g.future_valid[:T].all():
            continue
        err = np.linalg.norm(p.trajectories[:, :T] - g.future_xy[None, :T], axis=-1)  # (K, T)
        ades.append(float(err.mean(axis=1).min()))
        fdes.append(float(err[:, -1].min()))
    return {
        "num_gt": float(len(gts)),
        "num_pred": float(len(kept)),
        "num_matched": float(matched),
        "min_ade_m": float(np.mean(ades)) if ades else float("nan"),
        "min_fde_m": float(np.mean(fdes)) if fdes else float("nan"),
    }
