"""Diagnostic: which tracked input makes the traditional pipeline's GT-trained predictor miss.

The traditional pipeline (`vip3d predict --method traditional-kf|traditional-centerpoint`) runs over
the val split. Each reported track matched (2 m, as EPA) to a GT agent of its class with a full
future gets its minFDE with its tracked inputs and with some of them swapped for its GT agent's:
velocity, past centres, heading (the predictor frame's), all three, and all three plus the centre
(the predictor on GT inputs). A swap that closes most of the gap names the input that fails.
Columns "past N": tracks with N known past centres (0: born this frame).

    .venv/bin/python benchmarks/traditional_inputs.py --checkpoint RUN/checkpoint.pt \\
        --predictor CELL/predictor.pt --data DIR [--method traditional-kf] [--frame-heading motion]
"""
from __future__ import annotations

import argparse
from collections import defaultdict
from dataclasses import replace

import numpy as np

VARIANTS = ("tracked", "GT velocity", "GT past", "GT heading", "GT velocity + past + heading", "all GT (centre too)")


def _gt_inputs(gt, agents, past_steps: int):
    """(velocity (A, 2), past (A, Tp, 2) oldest first NaN-padded, yaw (A,), xy (A, 2)) of GT agents."""
    from vip3d.baselines.inputs import gt_past_xy
    return (np.nan_to_num(np.array([a.velocity[:2] for a in agents])), gt_past_xy(gt.reader, agents, past_steps),
            np.array([a.yaw for a in agents]), np.array([a.translation[:2] for a in agents]))


def main() -> int:
    """Run the pipeline over val, swap inputs on matched tracks, print minFDE per variant and class."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="ViP3D checkpoint (its detector)")
    ap.add_argument("--predictor", required=True, help="GT-trained trajectory predictor (predictor.pt)")
    ap.add_argument("--data", required=True)
    ap.add_argument("--method", default="traditional-kf", choices=("traditional-kf", "traditional-centerpoint"))
    ap.add_argument("--frame-heading", default="motion", choices=("box", "motion"))
    ap.add_argument("--future-steps", type=int, default=12)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    import torch

    from vip3d.baselines.inputs import motion_yaws
    from vip3d.baselines.pipelines import (build_baseline_pipeline, map_pieces, predict_trajectories,
                                           track_inputs)
    from vip3d.checkpoint import load_checkpoint
    from vip3d.data.dataset import scene_frames
    from vip3d.data.ground_truth import GroundTruth
    from vip3d.metrics.epa import match_agents
    from vip3d.metrics.prediction import min_fde_k

    torch.set_num_threads(args.threads)
    model, cfg = load_checkpoint(args.checkpoint)
    gt = GroundTruth(args.data, future_steps=args.future_steps)
    pipe = build_baseline_pipeline(args.method, model, cfg, args.predictor, reader=gt.reader,
                                   frame_heading=args.frame_heading)
    predictor, t_f = pipe.predictor, args.future_steps
    fde = defaultdict(list)  # (class, variant) -> minFDE per matched track
    known = defaultdict(list)  # class -> known past centres per matched track
    with torch.no_grad():
        for frame in scene_frames(gt.reader, "val", cfg.data, new_scene=pipe.reset):
            token = frame.sample_token[0]
            T = gt.reader.sample(token).T_global_ego
            ego_yaw = float(np.arctan2(T[1, 0], T[0, 0]))
            tracks, step_s = pipe.tracks(frame, T)
            pieces = map_pieces(gt.reader, token, cfg.data)
            for label, name in enumerate(("vehicle", "pedestrian")):
                mine = [t for t in tracks if t.label == label]
                agents = [a for a in gt.agents(token) if a.label == label and a.future_valid[:t_f].all()]
                if not mine or not agents:
                    continue
                m = match_agents(np.array([t.xyz[:2] for t in mine]), np.array([a.translation[:2] for a in agents]))
                pairs = [(int(p), agents[g]) for g, p in enumerate(m) if p >= 0]
                if not pairs:
                    continue
                matched = [mine[p] for p, _ in pairs]
                tr = track_inputs(matched, predictor.cfg.past_steps, args.frame_heading, step_s)
                g_vel, g_past, g_yaw, g_xy = _gt_inputs(gt, [a for _, a in pairs], predictor.cfg.past_steps)
                past_heading = tr.heading  # the frame's heading as the pipeline sets it, from the GT past
                if args.frame_heading == "motion":
                    past_heading = motion_yaws(tr.xy, g_past, np.array([t.yaw for t in matched]), step_s)
                swapped = {
                    "tracked": tr,
                    "GT velocity": replace(tr, velocity=g_vel),
                    "GT past": replace(tr, past_xy=g_past, heading=past_heading),
                    "GT heading": replace(tr, heading=g_yaw),
                    "GT velocity + past + heading": replace(tr, velocity=g_vel, past_xy=g_past, heading=g_yaw),
                    "all GT (centre too)": replace(tr, xy=g_xy, velocity=g_vel, past_xy=g_past, heading=g_yaw),
                }
                future = np.array([a.future_xy[:t_f] for _, a in pairs])
                ok = np.ones(future.shape[:2], dtype=bool)
                for v in VARIANTS:
                    trajs, _ = predict_trajectories(predictor, swapped[v], pieces, ego_yaw)
                    fde[name, v] += list(min_fde_k(trajs[:, :, :t_f], future, ok))
                known[name] += list(np.isfinite(tr.past_xy).all(axis=2).sum(axis=1))
    print(f"{args.method} on {args.data} (val), {args.checkpoint}, predictor {args.predictor}")
    for name in ("vehicle", "pedestrian"):
        k = np.array(known[name])
        if not len(k):
            continue
        groups = [("past 0", k == 0), ("past 1", k == 1), ("past 2", k == 2), ("past 3+", k >= 3)]
        print(f"\n{name}: {len(k)} matched tracks with a full future; " +
              ", ".join(f"{g} {int(s.sum())}" for g, s in groups))
        print("| inputs | minFDE [m] | median | hit (<= 2 m) | > 20 m | " + " | ".join(g for g, _ in groups) + " |")
        print("|---|---:|---:|---:|---:|" + "---:|" * len(groups))
        for v in VARIANTS:
            f = np.array(fde[name, v])
            by = " | ".join(f"{f[s].mean():.2f}" if s.any() else "–" for _, s in groups)
            print(f"| {v} | {f.mean():.2f} | {np.median(f):.2f} | {np.mean(f <= 2.0):.3f} | {np.mean(f > 20.0):.3f} | {by} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
