"""Diagnostic: how far a results file's trajectories reach, against how far the agents really go.

Over the split's samples with a full horizon, each GT agent with a full future matched (EPA's 2 m
bipartite matching on current position, the evaluation's class ranges) to a predicted agent of its
class gives its minFDE, its 6 s displacement, the displacement of the mode closest to its endpoint
("best") and of the farthest mode. Binned by the agents' displacement, this tells a decoder whose
modes cannot reach fast agents (all modes near the agent) from one whose modes reach but miss.

    .venv/bin/python benchmarks/endpoint_reach.py --results CELL/results.json --data DIR [--split val]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from vip3d.data import split_scene_names
from vip3d.data.ground_truth import GroundTruth
from vip3d.evaluate import EvalConfig, gt_arrays
from vip3d.metrics.epa import match_agents
from vip3d.metrics.prediction import fde_per_mode
from vip3d.metrics.results_file import CLASS_NAMES, load_results

BINS_M = (0.0, 2.0, 10.0, 25.0, 40.0, np.inf)  # edges of the GT 6 s displacement bins [m] (40: the heatmap grid)


def matched_rows(results, gt, split: str, cfg: EvalConfig) -> dict[str, np.ndarray]:
    """Per class, (n, 4): minFDE, GT displacement, best mode's and farthest mode's displacement [m]."""
    t, ranges = cfg.future_steps, dict(cfg.class_range_m)
    rows = {c: [] for c in CLASS_NAMES}
    for name in split_scene_names(gt.reader, split):
        tokens = gt.reader.scene(name).sample_tokens
        for token in tokens[:max(len(tokens) - t, 0)]:  # samples with a full horizon
            ego_xy = gt.reader.sample(token).T_global_ego[:2, 3]
            pred = results.samples.get(token)
            if pred is None:
                raise SystemExit(f"results lack sample {token} of split {split!r}; "
                                 "run `vip3d predict` on the same data and split")
            for label, cls in enumerate(CLASS_NAMES):
                agents, gt_xy = gt_arrays(gt, token, label, ego_xy, ranges[cls], cfg)
                p = pred.select((pred.labels == label) & (pred.scores >= cfg.min_pred_score)
                                & (np.linalg.norm(pred.translation[:, :2] - ego_xy, axis=1) < ranges[cls]))
                for g, j in enumerate(match_agents(p.translation[:, :2], gt_xy, cfg.epa.match_threshold_m)):
                    a = agents[g]
                    if j < 0 or not a.future_valid[:t].all():
                        continue
                    ends = p.trajectories[j, :, t - 1]  # (K, 2)
                    fde = fde_per_mode(p.trajectories[j, None, :, :t], a.future_xy[None, :t])[0]  # (K,)
                    reach = np.linalg.norm(ends - p.translation[j, :2], axis=1)
                    rows[cls].append((fde.min(), np.linalg.norm(a.future_xy[t - 1] - a.translation[:2]),
                                      reach[fde.argmin()], reach.max()))
    return {c: np.array(r, dtype=np.float64).reshape(-1, 4) for c, r in rows.items()}


def summary(rows: np.ndarray, hit_threshold_m: float) -> list[dict]:
    """One dict per displacement bin: count, mean minFDE, hit share, mean best / farthest reach."""
    out = []
    for lo, hi in zip(BINS_M[:-1], BINS_M[1:]):
        r = rows[(rows[:, 1] >= lo) & (rows[:, 1] < hi)]
        if len(r):
            out.append({"gt_displacement_m": [lo, hi], "n": len(r), "minFDE": r[:, 0].mean(),
                        "hit": (r[:, 0] <= hit_threshold_m).mean(), "best_reach_m": r[:, 2].mean(),
                        "farthest_reach_m": r[:, 3].mean(), "gt_displacement_mean_m": r[:, 1].mean()})
    return out


def main() -> None:
    """Entry point."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    args = ap.parse_args()
    cfg = EvalConfig()
    rows = matched_rows(load_results(args.results), GroundTruth(args.data, future_steps=cfg.future_steps),
                        args.split, cfg)
    report = {}
    for cls, r in rows.items():
        report[cls] = summary(r, cfg.epa.hit_threshold_m)
        reach = f"farthest mode at most {r[:, 3].max():.1f} m" if len(r) else "no matched agents"
        print(f"{cls}: {len(r)} matched agents with a full future; {reach}")
        print("  GT 6 s displacement | n | minFDE [m] | hit | best mode's reach [m] | farthest mode's reach [m]")
        for b in report[cls]:
            lo, hi = b["gt_displacement_m"]
            print(f"  {lo:4.0f} - {hi:<4.0f} m | {b['n']} | {b['minFDE']:.2f} | {b['hit']:.2f} | "
                  f"{b['best_reach_m']:.1f} | {b['farthest_reach_m']:.1f}")
    print(json.dumps(report))


if __name__ == "__main__":
    main()
