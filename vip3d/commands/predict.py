"""`vip3d predict --checkpoint RUN/checkpoint.pt --data DIR --out results.json`: online inference over a split."""
from __future__ import annotations

import argparse
from pathlib import Path

from vip3d.commands import add_set_argument
from vip3d.predict import FRAME_HEADINGS, METHODS, PredictRun, predict


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of `vip3d predict`."""
    p.add_argument("--checkpoint", required=True, type=Path, help="ViP3D checkpoint (RUN/checkpoint.pt)")
    p.add_argument("--data", required=True, type=Path, help="dataset root (nuScenes v1.0 layout)")
    p.add_argument("--split", default="val", help="split to run (default: val)")
    p.add_argument("--out", required=True, type=Path, help="results JSON to write (atomically)")
    p.add_argument("--method", default="vip3d", choices=METHODS, help="pipeline to run (default: vip3d)")
    p.add_argument("--predictor", type=Path, default=None,
                   help="trajectory-predictor checkpoint for the traditional / Table 3 pipelines")
    p.add_argument("--track-scores", type=float, nargs=2, metavar=("BIRTH", "MIN"), default=None,
                   help="traditional-* only: detection scores at which the Kalman / CenterPoint tracker starts a "
                        "track and below which it ignores a detection (default: the checkpoint's tracker "
                        "birth_score and miss_score)")
    p.add_argument("--frame-heading", choices=FRAME_HEADINGS, default="box",
                   help="traditional-* only: heading of each agent's predictor frame: its box's yaw (default) or "
                        "its track's direction of motion where it moves faster than 0.5 m/s (the frame its "
                        "GT-trained predictor learned in)")
    add_set_argument(p, "run with one inference-time track rule changed over the checkpoint's config, e.g. --set "
                        "model.track_rules.birth_score=0.5 (repeatable; only model.track_rules.*; snap_radius_m "
                        "also ran in training, so 0 measures the rule on a model trained with it)")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--scenes", nargs="*", default=None, help="only these scene names")
    p.add_argument("--shard", type=_shard, default=None, metavar="I/N",
                   help="only scenes i %% N == I of the split (or of --scenes): one part of the results, for "
                        "N processes side by side; `vip3d eval --results PART...` scores the parts as one file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _shard(text: str) -> tuple[int, int]:
    """`I/N` as (I, N); argparse turns the error into one line and exit 2."""
    index, _, count = text.partition("/")
    try:
        return int(index), int(count)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not I/N (e.g. 0/4)") from None


def run(args: argparse.Namespace) -> int:
    """Run the pipeline and write the results file."""
    import torch  # here, not at the top: keeps `vip3d predict --help` fast

    torch.set_num_threads(max(1, args.threads))
    summary = predict(PredictRun(checkpoint=args.checkpoint, data_dir=args.data, out=args.out, split=args.split,
                                 method=args.method, predictor=args.predictor, device=args.device,
                                 scenes=None if args.scenes is None else tuple(args.scenes),
                                 progress=not args.no_progress,
                                 track_scores=None if args.track_scores is None else tuple(args.track_scores),
                                 frame_heading=args.frame_heading, shard=args.shard,
                                 rule_overrides=tuple(args.set_items)))
    print(f"wrote {summary['out']}: {summary['samples']} samples of {summary['scenes']} scenes in "
          f"{summary['seconds']:.1f} s ({summary['seconds_per_frame'] * 1000:.0f} ms per frame)")
    return 0
