"""Diagnostic: how far and which way a results file's trajectories go, against where the agents really go.

Over the split's samples with a full horizon, each GT agent with a full future matched (EPA's 2 m
bipartite matching on current position, the evaluation's class ranges) to a predicted agent of its
class gives its minFDE, its 6 s displacement, the displacement of the mode closest to its endpoint
("best") and of the farthest mode. Binned by the agents' displacement, this tells a decoder whose
modes cannot reach fast agents (all modes near the agent) from one whose modes reach but miss.

Binned instead by the heading error of the predicted box (its yaw against the direction the agent
really goes in 6 s, for agents that go at least ``MOVED_M``), it tells whether a model's trajectories
follow its box yaw: the allocentric frame is turned by that yaw, so a head that cannot tell how wrong
its yaw is misses more where it is more wrong, while an egocentric head should not care.

    .venv/bin/python benchmarks/endpoint_reach.py --results CELL/results.json --data DIR [--split val] [--by heading]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from vip3d.data.ground_truth import GroundTruth
from vip3d.data.splits import split_scene_names
from vip3d.evaluate import EvalConfig, gt_arrays
from vip3d.metrics.detection import quaternion_yaws
from vip3d.metrics.epa import match_agents
from vip3d.metrics.prediction import fde_per_mode
from vip3d.metrics.results_file import CLASS_NAMES, load_results

BINS_M = (0.0, 2.0, 10.0, 25.0, 40.0, np.inf)  # edges of the GT 6 s displacement bins [m] (40: the heatmap grid)
HEADING_BINS_DEG = (0.0, 30.0, 90.0, 180.0001)  # edges of the box heading error bins [deg] (the last takes 180)
MOVED_M = 2.0  # --by heading: agents that go at least this far in 6 s (a direction to compare with)
COLUMNS = ("minFDE", "displacement", "best_reach", "farthest_reach", "heading_error_deg", "best_direction_error_deg")


def _angle_deg(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """|a - b| wrapped to [0, 180] degrees, angles in radians."""
    return np.degrees(np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi))


def matched_rows(results, gt, split: str, cfg: EvalConfig) -> dict[str, np.ndarray]:
    """Per class, (n, 6) with COLUMNS: minFDE, GT displacement, best mode's and farthest mode's
    displacement [m]; the predicted box yaw's and the best mode's direction error against the GT
    displacement's direction [deg] (NaN for an agent that goes less than MOVED_M)."""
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
                    offsets = ends - p.translation[j, :2]
                    reach = np.linalg.norm(offsets, axis=1)
                    best = fde.argmin()
                    go = a.future_xy[t - 1] - a.translation[:2]
                    box_err = best_err = np.nan
                    if np.linalg.norm(go) >= MOVED_M:
                        heading = np.arctan2(go[1], go[0])
                        box_err = _angle_deg(quaternion_yaws(p.rotation[j])[0], heading)
                        best_err = _angle_deg(np.arctan2(offsets[best, 1], offsets[best, 0]), heading)
                    rows[cls].append((fde.min(), np.linalg.norm(go), reach[best], reach.max(), box_err, best_err))
    return {c: np.array(r, dtype=np.float64).reshape(-1, len(COLUMNS)) for c, r in rows.items()}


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


def heading_summary(rows: np.ndarray, hit_threshold_m: float) -> list[dict]:
    """One dict per box heading error bin, agents that go at least MOVED_M: count, mean minFDE, hit
    share, median direction error of the best mode, mean GT displacement."""
    out = []
    rows = rows[~np.isnan(rows[:, 4])]
    for lo, hi in zip(HEADING_BINS_DEG[:-1], HEADING_BINS_DEG[1:]):
        r = rows[(rows[:, 4] >= lo) & (rows[:, 4] < hi)]
        if len(r):
            out.append({"heading_error_deg": [lo, min(hi, 180.0)], "n": len(r), "minFDE": r[:, 0].mean(),
                        "hit": (r[:, 0] <= hit_threshold_m).mean(),
                        "best_direction_error_deg_median": float(np.median(r[:, 5])),
                        "gt_displacement_mean_m": r[:, 1].mean()})
    return out


def main() -> None:
    """Entry point."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--by", choices=("displacement", "heading"), default="displacement",
                    help="bin the matched agents by their 6 s displacement, or by their predicted box's "
                         f"heading error (agents that go at least {MOVED_M:.0f} m)")
    args = ap.parse_args()
    cfg = EvalConfig()
    rows = matched_rows(load_results(args.results), GroundTruth(args.data, future_steps=cfg.future_steps),
                        args.split, cfg)
    report = {}
    for cls, r in rows.items():
        if args.by == "heading":
            report[cls] = heading_summary(r, cfg.epa.hit_threshold_m)
            moved = r[~np.isnan(r[:, 4])]
            print(f"{cls}: {len(moved)} matched agents that go at least {MOVED_M:.0f} m in 6 s; "
                  f"median box heading error {np.median(moved[:, 4]) if len(moved) else float('nan'):.0f} deg")
            print("  box heading error | n | minFDE [m] | hit | best mode's direction error, median [deg] | "
                  "GT displacement [m]")
            for b in report[cls]:
                lo, hi = b["heading_error_deg"]
                print(f"  {lo:3.0f} - {hi:<3.0f} deg | {b['n']} | {b['minFDE']:.2f} | {b['hit']:.2f} | "
                      f"{b['best_direction_error_deg_median']:.0f} | {b['gt_displacement_mean_m']:.1f}")
            continue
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
