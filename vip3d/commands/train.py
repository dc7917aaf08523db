"""`vip3d train`: train ViP3D on a nuScenes-format dataset (progress bar, checkpoints, --resume); under
`torchrun --nproc-per-node N` data-parallel over N processes (vip3d/distributed.py)."""
from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

from vip3d.commands import add_set_argument
from vip3d.config import PRESETS, Stage, apply_set, get_preset, load_config, perception_stage
from vip3d.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `vip3d train`."""
    parser.add_argument("--data", required=True, type=Path, help="dataset root (nuScenes layout)")
    parser.add_argument("--preset", default="cpu-small", choices=sorted(PRESETS), help="model/data/train preset")
    parser.add_argument("--config", type=Path, help="JSON or TOML file overriding preset fields")
    add_set_argument(parser)
    parser.add_argument("--out", required=True, type=Path, help="run directory (checkpoint.pt, metrics.jsonl)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    parser.add_argument("--stage", default="full", choices=[s.value for s in Stage],
                        help="full: ViP3D end to end (default); perception: the preset's backbone, FPN, image "
                             "head and DETR3D head as a single-frame detector (no tracking or trajectory losses; "
                             "as many frames per step as one of the preset's clips)")
    parser.add_argument("--init", type=Path,
                        help="start the perception part from this perception checkpoint or weights file "
                             "(e.g. weights/perception-cpu-small-cues.pt); the rest from scratch")
    parser.add_argument("--init-lr-scale", type=float, default=None, metavar="S",
                        help="with --init: the perception part trains at S x train.lr, the rest at train.lr "
                             "(default 0.1, DETR3D's multiple for its pretrained backbone; 1: one rate)")
    parser.add_argument("--feature-cache", type=Path, metavar="DIR",
                        help="freeze the backbone and FPN of --init and read their features from DIR, computed "
                             "once per image set (~5.7 MB per cpu-small frame and flip; see docs/CONTRACTS.md)")
    parser.add_argument("--freeze-backbone", action="store_true",
                        help="freeze the backbone and FPN of --init: computed every step without gradient, "
                             "not trained (about 2x the steps per hour on cpu-small; no disk); a resumed run "
                             "keeps how it started")
    parser.add_argument("--seed", type=int, default=0, help="seed of weights, data order and flips")
    parser.add_argument("--max-steps", type=int, help="total optimiser steps (also the schedule length)")
    parser.add_argument("--max-minutes", type=float,
                        help="stop with a checkpoint once the run has taken this many minutes in all "
                             "(a --resume counts the time before it)")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where to train")
    parser.add_argument("--threads", type=int, default=1,
                        help="CPU threads of torch; 2 only on an otherwise idle 2-core machine (shared: 7x slower)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Train; prints a one-line summary. Exit 0 on success."""
    import torch  # these two load torch: here, `vip3d train --help` stays fast

    from vip3d.train import TrainRun, train  # (torch)

    if not args.data.is_dir():
        raise UserError(f"{args.data}: dataset directory not found")
    if args.device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available here; use --device cpu")
    if args.max_steps is not None and args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")
    cfg = get_preset(args.preset)
    if args.config is not None:
        cfg = load_config(args.config, cfg)
    cfg = apply_set(cfg, args.set_items)
    if Stage(args.stage) is Stage.PERCEPTION:
        try:
            cfg = perception_stage(cfg)
        except ValueError as err:
            raise UserError(f"--stage perception: {err}") from None
    if args.init_lr_scale is not None and args.init is None:
        raise UserError("--init-lr-scale is the learning-rate multiple of the perception part --init loads: "
                        "give --init too (a --resume keeps the run's own)")
    if args.init_lr_scale is not None and not (math.isfinite(args.init_lr_scale) and args.init_lr_scale > 0):
        raise UserError(f"--init-lr-scale must be a positive number, got {args.init_lr_scale}")
    if args.threads < 1:
        raise UserError(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    rank = int(os.environ.get("RANK", "0"))  # under torchrun rank 0 reports for all
    try:
        summary = train(TrainRun(data_dir=args.data, cfg=cfg, out_dir=args.out, seed=args.seed, resume=args.resume,
                                 max_steps=args.max_steps, max_minutes=args.max_minutes, device=args.device,
                                 init=args.init, progress=not args.no_progress, feature_cache=args.feature_cache,
                                 freeze_backbone=args.freeze_backbone,
                                 init_lr_scale=TrainRun.init_lr_scale if args.init_lr_scale is None
                                 else args.init_lr_scale))
    except UserError:
        if rank != 0:  # rank 0 meets the same mistake, and torchrun stops this rank before it repeats the line
            time.sleep(5)
        raise
    if rank != 0:
        return 0
    print(f"vip3d train: {summary['step']} steps, loss {summary['last'].get('loss', float('nan')):.4f}, "
          f"{summary['mean_step_s']:.3f} s/step ({100 * summary['data_share']:.1f}% data), "
          f"checkpoint {summary['checkpoint']}")
    return 0
