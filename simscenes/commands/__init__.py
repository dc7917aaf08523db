"""One module per `simscenes` subcommand, and the dataset argument they share."""
from __future__ import annotations

import argparse
from pathlib import Path

from simscenes.errors import UserError


def add_dataset_argument(parser: argparse.ArgumentParser, help_text: str) -> None:
    """The dataset a reading command works on: `--data DIR`, spelled as in `vip3d`, or positional (as before)."""
    parser.add_argument("root", nargs="?", type=Path, metavar="DIR", help=f"{help_text} (or --data DIR)")
    parser.add_argument("--data", type=Path, default=None, metavar="DIR", help="the same, spelled as in vip3d")


def dataset_root(args: argparse.Namespace) -> Path:
    """The one dataset given, positionally or as --data; both (different) or neither is one line."""
    if args.root is not None and args.data is not None and args.root != args.data:
        raise UserError(f"two datasets given ({args.root} and --data {args.data}); give one")
    root = args.data if args.data is not None else args.root
    if root is None:
        raise UserError("give the dataset: --data DIR (or DIR)")
    return root
