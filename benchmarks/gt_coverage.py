"""Diagnostic: the share of GT agents near the ego that a results file puts a box on.

For every sample of the split and each class, the GT agents within ``--max-range`` of the ego (the
evaluation's filters) are matched one to one (EPA's bipartite matching on centres, 2 m) to the
results file's boxes of their class scoring at least ``--min-score``; the share matched is how many
agents the method found at all, before any ranking or trajectory. `make demo`'s figure: vehicles
within 30 m with a track box within 2 m.

    .venv/bin/python benchmarks/gt_coverage.py --results runs/demo/results.json --data runs/demo/data \
        [--split val] [--max-range 30] [--min-score 0]
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from vip3d.data.ground_truth import GroundTruth
from vip3d.evaluate import EvalConfig, gt_arrays
from vip3d.metrics.epa import match_agents
from vip3d.metrics.results_file import CLASS_NAMES, load_results


def coverage(results, gt, split: str, max_range_m: float, min_score: float, threshold_m: float = 2.0) -> dict:
    """{class: {"gt", "covered", "share"}} over the split's samples."""
    cfg = EvalConfig()
    out = {c: {"gt": 0, "covered": 0} for c in CLASS_NAMES}
    for token in gt.sample_tokens(split):
        ego_xy = gt.reader.sample(token).T_global_ego[:2, 3]
        pred = results.samples.get(token)
        for label, name in enumerate(CLASS_NAMES):
            _, gt_xy = gt_arrays(gt, token, label, ego_xy, max_range_m, cfg)
            mine = np.zeros(0, dtype=bool) if pred is None else (pred.labels == label) & (pred.scores >= min_score)
            pred_xy = np.zeros((0, 2)) if pred is None else pred.translation[mine, :2]
            matched = match_agents(pred_xy, gt_xy, threshold_m)
            out[name]["gt"] += len(gt_xy)
            out[name]["covered"] += int((matched >= 0).sum())
    for v in out.values():
        v["share"] = v["covered"] / v["gt"] if v["gt"] else float("nan")
    return out


def main() -> None:
    """Print (and write) the coverage per class."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", required=True, help="results JSON (vip3d predict)")
    parser.add_argument("--data", required=True, help="dataset root")
    parser.add_argument("--split", default="val")
    parser.add_argument("--max-range", type=float, default=30.0, help="GT agents within this distance of the ego [m]")
    parser.add_argument("--min-score", type=float, default=0.0, help="boxes scoring at least this")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    out = coverage(load_results(args.results), GroundTruth(args.data), args.split, args.max_range, args.min_score)
    for name, v in out.items():
        print(f"{name:10s} {v['covered']} of {v['gt']} GT agents within {args.max_range:g} m have a box within "
              f"2 m: {v['share']:.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
