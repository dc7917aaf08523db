"""`simscenes stats DIR`: how readable ambiguous agents' intents are from past motion vs from cues."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from simscenes.commands import add_dataset_argument, dataset_root
from simscenes.errors import UserError
from vip3d.files import write_bytes_atomic


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options."""
    add_dataset_argument(parser, "dataset root written by `simscenes generate`")
    parser.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")


def run(args: argparse.Namespace) -> int:
    """Read the dataset, fit the classifiers on train scenes, print the table (and JSON) for val."""
    root = dataset_root(args)
    # here: keeps `simscenes stats --help` fast
    from simscenes.stats import format_table, intent_readability, tracks_from_dataset

    tracks, splits = tracks_from_dataset(root)
    if not isinstance(splits, dict):
        raise UserError(f"{root}: simscenes_splits.json must be {{\"train\": [...], \"val\": [...]}}")
    sizes = f"{len(splits.get('train') or [])} train and {len(splits.get('val') or [])} val scenes"
    for split, purpose in (("train", "fit the classifiers on"), ("val", "score")):
        if not splits.get(split):
            raise UserError(f"{root}: the {split} split is empty ({sizes}), nothing to {purpose}; "
                            "generate 2 or more scenes")
    results = intent_readability(tracks, splits["train"], splits["val"])
    if not any(r["n_val"] for r in results.values()):
        raise UserError(f"{root}: no ambiguous agent in the val split ({sizes}), nothing to score; "
                        "generate more or longer scenes")
    print(format_table(results))
    if args.json is not None:
        write_bytes_atomic(args.json, json.dumps({"dataset": str(root), "groups": results}, indent=2).encode())
    return 0
