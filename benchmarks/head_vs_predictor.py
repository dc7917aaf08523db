"""ViP3D's own head against a separate predictor on the same tracks, and what the predictor needs.

Table 2 compares ViP3D's head with a trajectory predictor trained on ViP3D's tracks, each scored by its
own EPA. This takes detection out of the comparison: ViP3D runs online over val, and every reported
track matched to a GT agent of its class within 2 m (one with a future) is scored twice, by the
head's K trajectories and by the predictor's, on the best mode's error at the agent's last valid
future step (a hit: within 2 m, EPA's threshold). The predictors learn from the same model's tracks
of the train split, as the grid's ``predictor/tracks`` cell does, at other budgets (steps x agents
per step, learning rate: the head trains at cpu-small's 4e-4) and with their inputs taken away
(the track's past centres, its regressed velocity) or the track's query added. Agents are banded
by class and by how far they move over the horizon.

    python benchmarks/head_vs_predictor.py --checkpoint CKPT --data DIR [--cache pairs.pt] [--out table.md]

The ViP3D passes (val, then train for the predictors' data) take most of the time (~0.8 s per frame
with one thread on a 2-core AVX2 host); ``--cache`` keeps their output, so a second run only trains.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from vip3d.baselines.inputs import concat_batches
from vip3d.baselines.pipelines import (QueryTrackPipeline, map_pieces, match_tracks, matched_track_batch,
                                       tracked_training_batch)
from vip3d.baselines.predictor import AgentBatch, PredictorTrainConfig, train_predictor
from vip3d.data.dataset import scene_frames
from vip3d.data.ground_truth import GroundTruth
from vip3d.experiments.options import PRESETS
from vip3d.global_frame import frame_prediction_to_global
from vip3d.inference import load_checkpoint

HIT_M = 2.0
BANDS = (
    ("vehicle, moves < 1 m", 0, 0.0, 1.0),
    ("vehicle, 1-10 m", 0, 1.0, 10.0),
    ("vehicle, >= 10 m", 0, 10.0, np.inf),
    ("pedestrian, < 1 m", 1, 0.0, 1.0),
    ("pedestrian, 1-4 m", 1, 1.0, 4.0),
    ("pedestrian, >= 4 m", 1, 4.0, np.inf),
)


@dataclass(frozen=True)
class Variant:
    """A predictor: its training budget and which inputs it keeps."""

    name: str
    train: PredictorTrainConfig
    past: bool = True
    velocity: bool = True
    query: bool = False
    map: bool = True


DEFAULT = PRESETS["cpu-small"].predictor_train
SMALL = PredictorTrainConfig(steps=3000, batch_size=32)
VARIANTS = (
    Variant("predictor, the grid's budget (3000 x 128, lr 2e-3)", replace(DEFAULT, max_minutes=None)),
    Variant("predictor, 3000 x 128 at the head's lr 4e-4", replace(DEFAULT, lr=4e-4, max_minutes=None)),
    Variant("predictor, 3000 x 32, lr 2e-3", SMALL),
    Variant("predictor, 3000 x 32 at lr 4e-4", replace(SMALL, lr=4e-4)),
    Variant("3000 x 32: without the past centres", SMALL, past=False),
    Variant("3000 x 32: without the velocity", SMALL, velocity=False),
    Variant("3000 x 32: neither (class, size, map)", SMALL, past=False, velocity=False),
    Variant(
        "3000 x 32: the query instead (+ class, size, map)", SMALL, past=False, velocity=False, query=True
    ),
    Variant("3000 x 32: the query added to the box track", SMALL, query=True),
    Variant(
        "3000 x 32: the query alone, no map (+ class, size)",
        SMALL,
        past=False,
        velocity=False,
        query=True,
        map=False,
    ),
    Variant("3000 x 32: class and size alone, no map", SMALL, past=False, velocity=False, map=False),
)


@dataclass
class ValPairs:
    """The matched val tracks: class (A,), the head's trajectories (A, K, T, 2) [m, global], the GT
    future (A, T, 2) [m, global] and its validity (A, T), and the predictor's inputs for them."""

    label: np.ndarray
    head: np.ndarray
    future: np.ndarray
    future_valid: np.ndarray
    inputs: AgentBatch


def val_pairs(model, cfg, gt: GroundTruth, pcfg, match_m: float = HIT_M) -> ValPairs:
    """ViP3D online over val; the head's trajectories and the predictor inputs of each track matched
    to a GT agent within ``match_m``."""
    pipe = QueryTrackPipeline(model, cfg, None, gt.reader, True, past_steps=pcfg.past_steps)
    label, head, future, future_valid, batches = [], [], [], [], []
    with torch.no_grad():
        for frame in scene_frames(gt.reader, "val", cfg.data, new_scene=pipe.reset):
            token = frame.sample_token[0]
            T = gt.reader.sample(token).T_global_ego
            tracks = pipe.tracks(frame, T)
            pairs = match_tracks(tracks, gt.agents(token), pcfg.future_steps, match_m)
            if not pairs:
                continue
            # the pipeline's tracks are the prediction's, in its order, with the head's trajectories
            trajectories = frame_prediction_to_global(pipe.last_prediction, T).trajectories
            batch = matched_track_batch(pcfg, map_pieces(gt.reader, token, cfg.data), tracks, pairs, T, True)
            label += [tracks[i].label for i, _ in pairs]
            head += [trajectories[i][..., :2] for i, _ in pairs]
            future.append(np.array([a.future_xy[: pcfg.future_steps] for _, a in pairs]))
            future_valid.append(np.array([a.future_valid[: pcfg.future_steps] for _, a in pairs]))
            batches.append(batch)
    if not batches:
        raise SystemExit("ViP3D tracked no GT agent on val: nothing to compare")
    return ValPairs(np.array(label), np.array(head), np.concatenate(future), np.concatenate(future_valid),
                    concat_batches(batches))


def min_final_error(traj: np.ndarray, future: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(A, K, T, 2) trajectories, (A, T, 2) futures, (A, T) validity -> (A,) the best mode's error at
    each agent's last valid step [m] (any frame, as long as both are in the same one)."""
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    a = np.arange(len(future))
    return np.linalg.norm(traj[a, :, last] - future[a, last][:, None], axis=-1).min(axis=1)


def move_over_horizon(batch: AgentBatch) -> np.ndarray:
    """(A,) how far each agent is at its last valid future step from where it is now [m] (the batch's
    futures are in the agent's frame, whose origin is its centre)."""
    fut, valid = batch.future.numpy(), batch.future_valid.numpy()
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    return np.linalg.norm(fut[np.arange(len(fut)), last], axis=-1)


def inputs_of(batch: AgentBatch, v: Variant) -> AgentBatch:
    """``batch`` with the inputs ``v`` leaves out zeroed (the past and the map marked unknown) or dropped."""
    b = replace(batch, query=batch.query if v.query else None)
    if not v.past:
        b.past, b.past_valid = torch.zeros_like(b.past), torch.zeros_like(b.past_valid)
    if not v.velocity:
        b.attrs = b.attrs.clone()
        b.attrs[:, 4:6] = 0.0  # vx, vy [m/s, agent frame]
    if not v.map:
        b.map_valid = torch.zeros_like(b.map_valid)  # the attention sees only its no-map key
    return b


def table(errors: dict[str, np.ndarray], label: np.ndarray, move: np.ndarray) -> str:
    """Markdown: per row, hit share / median error in each band and over all agents."""
    masks = [(name, (label == c) & (move >= lo) & (move < hi)) for name, c, lo, hi in BANDS]
    head = (
        "| matched val tracks | "
        + " | ".join(f"{n} ({m.sum()})" for n, m in masks)
        + f" | all ({len(label)}) |"
    )
    lines = [head, "|---|" + "---:|" * (len(masks) + 1)]
    for name, e in errors.items():
        cells = [
            f"{(e[m] <= HIT_M).mean():.2f} / {np.median(e[m]):.2f}" if m.any() else "-" for _, m in masks
        ]
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {(e <= HIT_M).mean():.2f} / {np.median(e):.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument(
        "--cache", type=Path, default=None, help="the ViP3D passes' output: read if there, else written"
    )
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--rows", nargs="*", default=None, help="only the predictors whose name contains one of these"
    )
    ap.add_argument("--steps", type=int, default=None,
                    help="every predictor's optimiser steps (default: each row's own; fewer: a smoke run)")
    ap.add_argument("--match-m", type=float, default=HIT_M,
                    help=f"a track's match to a GT agent [m] (default {HIT_M:g}; larger only for smoke runs)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    pcfg = PRESETS["cpu-small"].predictor
    if args.cache is not None and args.cache.is_file():
        saved = torch.load(args.cache, weights_only=False)  # a file this script wrote: not from elsewhere
        train = saved.pop("train")
        val = ValPairs(**saved)
    else:
        model, cfg = load_checkpoint(args.checkpoint)
        gt = GroundTruth(args.data, future_steps=pcfg.future_steps)
        qcfg = replace(pcfg, query_dim=cfg.model.head.hidden_dim)
        t0 = time.perf_counter()
        val = val_pairs(model, cfg, gt, qcfg, args.match_m)
        train = tracked_training_batch(model, cfg, gt.reader, gt, "train", qcfg, True, args.match_m)
        print(f"ViP3D over val and train: {time.perf_counter() - t0:.0f} s", flush=True)
        if args.cache is not None:
            torch.save({**vars(val), "train": train}, args.cache)
    print(f"{len(train)} training agents, {len(val.label)} matched val tracks", flush=True)
    errors = {"ViP3D's own head": min_final_error(val.head, val.future, val.future_valid)}
    query_dim = int(val.inputs.query.shape[1])
    for v in VARIANTS if args.rows is None else [v for v in VARIANTS if any(r in v.name for r in args.rows)]:
        t0 = time.perf_counter()
        cfg_v = replace(pcfg, query_dim=query_dim if v.query else 0)
        budget = v.train if args.steps is None else replace(v.train, steps=args.steps)
        net, _ = train_predictor(inputs_of(train, v), cfg_v, budget, seed=args.seed)
        with torch.no_grad():
            traj, _ = net(inputs_of(val.inputs, v))
        errors[v.name] = min_final_error(
            traj.numpy(), val.inputs.future.numpy(), val.inputs.future_valid.numpy()
        )
        print(f"{v.name}: {time.perf_counter() - t0:.0f} s", flush=True)
    text = (
        f"hit (best of K within {HIT_M:g} m at the last valid step) / median error [m], by the GT move "
        "over the horizon\n\n" + table(errors, val.label, move_over_horizon(val.inputs))
    )
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
