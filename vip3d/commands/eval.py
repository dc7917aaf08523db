"""`vip3d eval --results FILE --data DIR`: the paper's metrics of a results file, as JSON and Markdown."""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from vip3d.errors import UserError
from vip3d.evaluate import SUBSETS, EvalConfig, evaluate_files, format_markdown
from vip3d.files import write_json_atomic, write_text_atomic
from vip3d.metrics.epa import EPAConfig
from vip3d.output_paths import check_output_file


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of `vip3d eval`."""
    p.add_argument("--results", required=True, type=Path, nargs="+",
                   help="results JSON written by `vip3d predict`, or every part of one (`vip3d predict --shard I/N`)")
    p.add_argument("--data", required=True, type=Path, help="dataset root (nuScenes v1.0 layout)")
    p.add_argument("--split", default="val", help="split to evaluate (default: val)")
    p.add_argument("--subset", choices=SUBSETS, default="all",
                   help="score prediction only on these GT agents (SimScenes cues): ambiguous = intent not "
                        "readable from motion; cued = ambiguous and showing a cue of it (default: all)")
    p.add_argument("--out", type=Path, default=None,
                   help="metrics JSON to write (a .md table is written beside it)")
    p.add_argument("--future-steps", type=int, default=12, help="future keyframes scored (default 12 = 6 s)")
    p.add_argument("--min-score", type=float, default=0.0,
                   help="drop predictions below this detection score for EPA/minADE/minFDE/MR (default 0)")
    p.add_argument("--fp-penalty", type=float, default=0.5, help="EPA's alpha (default 0.5)")
    p.add_argument("--max-range", type=float, default=None,
                   help="evaluate only within this distance of the ego [m] (caps the class ranges 50 / 40 m)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _clean(obj):
    """JSON-safe copy: NaN becomes null (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and math.isnan(obj):
        return None
    return obj


def _check_flags(args: argparse.Namespace) -> None:
    """One line naming the flag for a value the metrics cannot use (NaN passes argparse's float)."""
    if args.future_steps < 1:
        raise UserError(f"--future-steps must be >= 1, got {args.future_steps}")
    if not (math.isfinite(args.fp_penalty) and args.fp_penalty >= 0):
        raise UserError(f"--fp-penalty must be a finite number >= 0, got {args.fp_penalty}")
    if not math.isfinite(args.min_score):
        raise UserError(f"--min-score must be a finite number, got {args.min_score}")


def run(args: argparse.Namespace) -> int:
    """Evaluate, print the table, write JSON (+ Markdown) if asked."""
    _check_flags(args)
    if args.out is not None:  # before the evaluation, not after printing its table
        check_output_file(args.out)
        check_output_file(args.out.with_suffix(".md"))
    ranges = EvalConfig().class_range_m
    if args.max_range is not None:
        if not args.max_range > 0:
            raise UserError(f"--max-range must be > 0 m, got {args.max_range}")
        ranges = tuple((name, min(r, args.max_range)) for name, r in ranges)
    cfg = EvalConfig(future_steps=args.future_steps, min_pred_score=args.min_score, class_range_m=ranges,
                     epa=EPAConfig(fp_penalty=args.fp_penalty), subset=args.subset)
    metrics = evaluate_files(args.results, args.data, args.split, cfg, progress=not args.no_progress)
    table = format_markdown(metrics)
    if args.out is not None:  # first: a disk that fills now is one line, not a table and then an error
        write_json_atomic(args.out, _clean(metrics))
        write_text_atomic(args.out.with_suffix(".md"), table)
    print(table, end="")
    if args.out is not None:
        print(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    return 0
