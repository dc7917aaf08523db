"""`simscenes validate DIR [--dataset-version NAME]`: one line per problem, exit code 1 if there are any;
a DIR that is no dataset folder (missing, a file, no v1.0-* tables) is a usage error (exit 2)."""
from __future__ import annotations

import argparse
import sys

from simscenes.commands import add_dataset_argument, dataset_root
from simscenes.errors import UserError
from vip3d.commands import add_dataset_version_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `simscenes validate`."""
    add_dataset_argument(parser, "dataset root (holds v1.0-*/, samples/, maps/)")
    add_dataset_version_argument(parser, "table folder to check, e.g. v1.0-mini (default: the only v1.0-* folder)")
    parser.add_argument("--max-problems", type=int, default=200, help="stop listing after this many")


def run(args: argparse.Namespace) -> int:
    """Validate and print the problems (or a one-line OK)."""
    root = dataset_root(args)
    # here: keeps `simscenes validate --help` fast
    from simscenes.validate import find_table_dir, validate_dataset

    if args.max_problems < 0:
        raise UserError(f"--max-problems must be >= 0, got {args.max_problems}")
    if not root.exists():
        raise UserError(f"{root}: no such folder; give a dataset root (it holds v1.0-*/, samples/, maps/)")
    if not root.is_dir():
        raise UserError(f"{root} is a file; give a dataset root folder (it holds v1.0-*/, samples/, maps/)")
    table_dir, why = find_table_dir(root, args.version)
    if table_dir is None:
        raise UserError(why)
    report = validate_dataset(root, args.version)
    for line in report.problems[: args.max_problems]:
        print(line)
    if len(report.problems) > args.max_problems:
        print(f"... and {len(report.problems) - args.max_problems} more problems")
    if report.problems:
        print(f"{root}: {len(report.problems)} problem(s)", file=sys.stderr)
        return 1
    print(f"{report.table_dir}: OK ({report.summary})")
    return 0
