"""`simscenes view DIR [--scene NAME] [-o scene.rrd] [--png-dir DIR]`: look at a generated scene (it
writes only what -o / --png-dir ask for)."""
from __future__ import annotations

import argparse
from pathlib import Path

from simscenes.commands import add_dataset_argument, dataset_root
from vip3d.commands import add_dataset_version_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `simscenes view`."""
    add_dataset_argument(parser, "dataset root (written by `simscenes generate`)")
    parser.add_argument("--scene", default=None, help="scene name (default: the first scene)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="rerun recording to write (.rrd); this and/or --png-dir is required")
    parser.add_argument("--png-dir", type=Path, default=None,
                        help="write a six-camera mosaic and a bird's-eye PNG per picked keyframe here")
    parser.add_argument("--keyframes", default="mid",
                        help="keyframes that get pictures: mid (default), all, or indices like 0,10,-1")
    add_dataset_version_argument(parser, "table folder v1.0-NAME (default: the only one)")
    parser.add_argument("--no-images", action="store_true",
                        help="leave the camera images out of the recording (a much smaller file)")
    parser.add_argument("--no-lidar", action="store_true", help="leave the LIDAR_TOP point clouds out of the recording")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Write the recording (and pictures) and print where they are."""
    from simscenes.view import view_scene  # here: keeps `simscenes view --help` fast

    written = view_scene(dataset_root(args), args.scene, args.output, args.png_dir, args.keyframes,
                         images=not args.no_images, progress=not args.no_progress, version=args.version,
                         lidar=not args.no_lidar)
    for path in written:
        print(path)
    rrd = next((p for p in written if p.suffix == ".rrd"), None)
    if rrd is not None:
        print(f"open the recording with: rerun {rrd}")
    return 0
