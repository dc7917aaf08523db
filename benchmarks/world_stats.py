"""Simulate scenes (no rendering) and report sim time per scene and intent readability (motion vs cues).

    .venv/bin/python benchmarks/world_stats.py --scenes 96 --noise 0
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from simscenes.config import PRESETS
from simscenes.scene import simulate_scene, town_for_scene
from simscenes.stats import format_table, intent_readability, tracks_from_records


def main() -> None:
    """Entry point."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=96)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", default=None, help="comma-separated town kinds (default: the preset's)")
    args = ap.parse_args()
    cfg = dataclasses.replace(PRESETS[args.preset], cue_noise=args.noise)
    if args.kinds:
        cfg = dataclasses.replace(cfg, town_kinds=tuple(args.kinds.split(",")))
    records, times, near = [], [], []
    for i in range(args.scenes):
        town = town_for_scene(cfg, args.seed, i)
        t0 = time.process_time()
        rec = simulate_scene(cfg, town, int(np.random.SeedSequence([args.seed, i]).generate_state(1)[0]),
                             name=f"scene-{i:04d}")
        times.append(time.process_time() - t0)
        records.append(rec)
        near.append(np.mean([sum(np.linalg.norm(a.translation[:2] - kf.T_global_ego[:2, 3]) < 60 for a in kf.agents)
                             for kf in rec.keyframes]))
    names = [r.name for r in records]
    val = set(names[::5])
    res = intent_readability(tracks_from_records(records), [n for n in names if n not in val], sorted(val))
    print(format_table(res))
    print(f"sim CPU time per scene: mean {np.mean(times):.3f} s, max {np.max(times):.3f} s; "
          f"agents within 60 m of the ego: mean {np.mean(near):.1f}")
    print(json.dumps({"sim_s_mean": float(np.mean(times)), "agents_60m": float(np.mean(near)), "groups": res}))


if __name__ == "__main__":
    main()
