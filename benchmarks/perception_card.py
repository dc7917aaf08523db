"""A perception checkpoint's detection figures, as its card in weights/ quotes them.

The detector alone (``vip3d predict --method detections``) over a split, then the evaluation over the
full class ranges (vehicles 50 m, pedestrians 40 m) and within 30 m of the ego: AP at the 2 m and
4 m centre-distance thresholds per class, the mean AP over the nuScenes thresholds, and the
true-positive errors (ATE, AOE). The image convolutions run in the precision this host's AUTO picks
unless ``--precision`` says otherwise (bfloat16 and float32 give slightly different boxes, so a card
quotes both).

    .venv/bin/python benchmarks/perception_card.py --weights weights/perception-cpu-small-cues.pt \
        --data DIR --split val [--precision auto|float32|bfloat16] [--threads 2] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch

import vip3d.model.precision as precision
from vip3d.evaluate import EvalConfig, evaluate_files
from vip3d.metrics.results_file import CLASS_NAMES
from vip3d.predict import PredictRun, predict

RANGES = {"full": None, "within_30m": 30.0}


def figures(metrics: dict) -> dict:
    """Per class: AP at 2 m and 4 m, mean AP over the thresholds, ATE [m], AOE [rad]."""
    out = {}
    for c in CLASS_NAMES:
        m = metrics["per_class"][c]
        out[c] = {"AP@2m": m["AP_by_threshold"]["2"], "AP@4m": m["AP_by_threshold"]["4"], "mAP": m["mAP"],
                  "ATE": m["ATE"], "AOE": m["AOE"]}
    return out


def card_figures(weights: Path, data: Path, split: str, mode: str = "auto", progress: bool = False) -> dict:
    """{"precision": ..., "full": {class: figures}, "within_30m": {...}} of ``weights`` on ``data``'s split."""
    if mode != "auto":  # the convolutions' format: AUTO resolves through this probe
        precision.cpu_has_bf16_units = lambda: mode == "bfloat16"
    used = precision.resolve_precision(precision.ImagePrecision.AUTO, torch.device("cpu")).value
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "results.json"
        predict(PredictRun(checkpoint=weights, data_dir=data, out=results, split=split, method="detections",
                           progress=progress))
        out = {"precision": used, "split": split}
        for name, cap in RANGES.items():
            ranges = EvalConfig().class_range_m
            if cap is not None:
                ranges = tuple((c, min(r, cap)) for c, r in ranges)
            out[name] = figures(evaluate_files(results, data, split, EvalConfig(class_range_m=ranges)))
    return out


def main() -> None:
    """Print (and write) the card figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True, type=Path, help="weights file or a run's checkpoint.pt")
    parser.add_argument("--data", required=True, type=Path, help="dataset root")
    parser.add_argument("--split", default="val", help="split to evaluate (train, val, all)")
    parser.add_argument("--precision", default="auto", choices=("auto", "float32", "bfloat16"))
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    out = card_figures(args.weights, args.data, args.split, args.precision, progress=True)
    for name in RANGES:
        for c in CLASS_NAMES:
            f = out[name][c]
            print(f"{name:11s} {c:10s} AP@2m {f['AP@2m']:.3f}  AP@4m {f['AP@4m']:.3f}  mAP {f['mAP']:.3f}  "
                  f"ATE {f['ATE']:.3f} m  AOE {f['AOE']:.3f} rad")
    print(f"(image convolutions in {out['precision']}, split {args.split})")
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
