"""`vip3d export-weights --checkpoint RUN/checkpoint.pt --out weights/NAME.pt`: perception weights for --init."""
from __future__ import annotations

import argparse
from pathlib import Path

from vip3d.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `vip3d export-weights`."""
    parser.add_argument("--checkpoint", required=True, type=Path, help="a run's checkpoint.pt (or a weights file)")
    parser.add_argument("--out", required=True, type=Path,
                        help="weights file to write; its folder's SHA256SUMS gets its sha256")
    parser.add_argument("--no-manifest", action="store_true", help="do not touch the folder's SHA256SUMS")


def run(args: argparse.Namespace) -> int:
    """Export; prints the file, its size and sha256."""
    from vip3d.weights import export_weights  # torch at import: keeps `vip3d export-weights --help` fast

    if args.out.exists() and args.out.is_dir():
        raise UserError(f"{args.out}: is a folder; give the weights file's path")
    if args.out.resolve() == args.checkpoint.resolve():
        raise UserError(f"{args.out}: would overwrite the checkpoint it reads")
    sha = export_weights(args.checkpoint, args.out, update_manifest=not args.no_manifest)
    print(f"vip3d export-weights: {args.out} ({args.out.stat().st_size / 2**20:.1f} MiB) sha256 {sha}")
    return 0
