"""Diagnostic: what ViP3D's agent queries know of an agent's future, beside its box and its past.

ViP3D runs online over the train and val splits (as for Table 2); each reported track matched (2 m)
to a GT agent gives the inputs of a trajectory predictor (the track's past centres, its box's size
and velocity, the map near it, its detached agent query) and the GT future as the target. The same
predictor (the grid's cpu-small sizes and training) is trained on the train split with some inputs
masked, and scored on val on the same tracks: minFDE and hit share (minFDE <= 2 m) of the agents
with a full future. If "query + box + map" is as good as "past + box + map", the queries hold the
motion and ViP3D's own trajectory head is short of training, not of information; if it is no better
than "box + map", they hold nothing of the motion.

    .venv/bin/python benchmarks/query_content.py --checkpoint RUN/checkpoint.pt --data DIR [--threads 2]
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

# name -> (past, velocity, query) kept
VARIANTS = {
    "past + box + map + query": (True, True, True),
    "past + box + map": (True, True, False),
    "query + box + map": (False, False, True),
    "box + map": (False, False, False),
}


def masked(batch, past: bool, velocity: bool, query: bool):
    """``batch`` with the past centres, the box velocity and / or the query taken away."""
    import torch
    attrs = batch.attrs.clone()
    if not velocity:
        attrs[:, 4:6] = 0.0
    return replace(batch, attrs=attrs,
                   past=batch.past if past else torch.zeros_like(batch.past),
                   past_valid=batch.past_valid if past else torch.zeros_like(batch.past_valid),
                   query=batch.query if query else None)


def scores(predictor, batch) -> dict[str, tuple[float, float, int]]:
    """{class: (minFDE [m], hit share, agents)} over the agents of ``batch`` with a full future."""
    import torch

    from vip3d.metrics.prediction import min_fde_k
    with torch.no_grad():
        local, _ = predictor(batch)
    full = batch.future_valid.all(dim=1).numpy()
    fde = min_fde_k(local.double().numpy()[full], batch.future.double().numpy()[full],
                    batch.future_valid.numpy()[full])
    vehicle = batch.attrs[:, 0].numpy()[full] > 0.5
    out = {}
    for name, sel in (("vehicle", vehicle), ("pedestrian", ~vehicle)):
        out[name] = (float(fde[sel].mean()), float(np.mean(fde[sel] <= 2.0)), int(sel.sum())) if sel.any() \
            else (float("nan"), float("nan"), 0)
    return out


def main() -> int:
    """Collect the tracks of both splits, train the predictor per input set, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="ViP3D checkpoint")
    ap.add_argument("--data", required=True)
    ap.add_argument("--seed", type=int, default=0, help="predictor training seed")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    import torch

    from vip3d.baselines.pipelines import tracked_training_batch
    from vip3d.baselines.predictor import train_predictor
    from vip3d.checkpoint import load_checkpoint
    from vip3d.data.ground_truth import GroundTruth
    from vip3d.experiments.options import PRESETS

    torch.set_num_threads(args.threads)
    preset = PRESETS["cpu-small"]
    model, cfg = load_checkpoint(args.checkpoint)
    pcfg = replace(preset.predictor, query_dim=cfg.model.head.hidden_dim)
    gt = GroundTruth(args.data, future_steps=pcfg.future_steps)
    t0 = time.perf_counter()
    batches = {split: tracked_training_batch(model, cfg, gt.reader, gt, split, pcfg, True,
                                             preset.track_match_threshold_m) for split in ("train", "val")}
    print(f"{args.checkpoint} on {args.data}: tracks of train / val {len(batches['train'])} / "
          f"{len(batches['val'])} matched agents ({time.perf_counter() - t0:.0f} s)")
    print("\n| predictor inputs | vehicle minFDE [m] / hit | pedestrian minFDE [m] / hit | train s |")
    print("|---|---|---|---:|")
    for name, keep in VARIANTS.items():
        cfg_v = pcfg if keep[2] else replace(pcfg, query_dim=0)
        net, info = train_predictor(masked(batches["train"], *keep), cfg_v, preset.predictor_train, seed=args.seed)
        s = scores(net, masked(batches["val"], *keep))
        cells = " | ".join(f"{s[c][0]:.2f} / {s[c][1]:.3f} ({s[c][2]})" for c in ("vehicle", "pedestrian"))
        print(f"| {name} | {cells} | {info['seconds']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
