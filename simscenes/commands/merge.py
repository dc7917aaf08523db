"""`simscenes merge OUT PART...`: join the shards of `simscenes generate --shard I/N` into one dataset."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `simscenes merge`."""
    parser.add_argument("out", type=Path, help="the merged dataset's root (new or empty folder)")
    parser.add_argument("parts", type=Path, nargs="+", help="the shard folders, one per --shard I/N")


def run(args: argparse.Namespace) -> int:
    """Merge, and print a one-line summary."""
    from simscenes.merge import merge_shards  # here: keeps `simscenes merge --help` fast

    counts = merge_shards(args.out, args.parts)
    print(f"{args.out}: {counts['scene']} scenes, {counts['sample']} samples, "
          f"{counts['sample_annotation']} annotations (merged from {len(args.parts)} parts)")
    return 0
