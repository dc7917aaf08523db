"""`vip3d visualize --data DIR [--results FILE] [-o pred.rrd] [--png-dir DIR] [--scene NAME]`: it writes
only what -o / --png-dir ask for, as `simscenes view` does."""
from __future__ import annotations

import argparse
from pathlib import Path

from vip3d.commands import add_dataset_version_argument
from vip3d.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `vip3d visualize`."""
    parser.add_argument("--data", required=True, type=Path, help="dataset root (nuScenes layout)")
    add_dataset_version_argument(parser, "table folder v1.0-NAME (default: the only one)")
    parser.add_argument("--results", type=Path, default=None,
                        help="results JSON of `vip3d predict` (default: ground truth only)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="rerun recording to write (.rrd); this and/or --png-dir is required")
    parser.add_argument("--scene", default=None,
                        help="scene name (default: the first scene the results cover)")
    parser.add_argument("--metrics", type=Path, default=None,
                        help="metrics JSON of `vip3d eval --out`: its Markdown table is shown in the recording")
    parser.add_argument("--png-dir", type=Path, default=None,
                        help="write a six-camera mosaic and a bird's-eye PNG per picked keyframe here")
    parser.add_argument("--keyframes", default="mid",
                        help="keyframes that get pictures: mid (default), all, or indices like 0,10,-1")
    parser.add_argument("--score-threshold", type=float, default=0.3,
                        help="predictions below this detection score are not drawn (default 0.3)")
    parser.add_argument("--no-images", action="store_true",
                        help="leave the camera images out of the recording (a much smaller file)")
    parser.add_argument("--no-lidar", action="store_true", help="leave the LIDAR_TOP point clouds out of the recording")
    # Before -o was required, --no-recording turned the default recording off; leaving -o out does now.
    parser.add_argument("--no-recording", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Write the recording and pictures, then print where they are and how to open them."""
    # matplotlib and rerun load with these: here, `vip3d visualize --help` stays fast
    from vip3d.viz.outputs import VisualizeRequest, pick_scene, require_output, visualize
    from vip3d.viz.recording import RecordingOptions
    from vip3d.viz.results import load_results
    from vip3d.viz.scene import DatasetView

    if not 0.0 <= args.score_threshold <= 1.0:
        raise UserError(f"--score-threshold {args.score_threshold}: must be in [0, 1]")
    if args.no_recording and args.output is not None:
        raise UserError("--no-recording and -o contradict each other: give -o for a recording, leave it out for none")
    require_output(args.output, args.png_dir)
    data = DatasetView(args.data, args.version)
    results = load_results(args.results) if args.results is not None else None
    summary = None
    if args.metrics is not None:
        table = args.metrics.with_suffix(".md")
        if not table.is_file():
            raise UserError(f"{table}: no Markdown table beside {args.metrics} (write both with `vip3d eval --out`)")
        summary = table.read_text()
    scene = pick_scene(data, results, args.scene)
    req = VisualizeRequest(scene=scene, recording=args.output,
                           png_dir=args.png_dir, keyframes=args.keyframes,
                           options=RecordingOptions(args.score_threshold, images=not args.no_images,
                                                    lidar=not args.no_lidar),
                           progress=not args.no_progress, summary_markdown=summary)
    shown, written = visualize(data, results, req)
    for path in written:
        print(path)
    if results is not None and not any(results.by_sample.get(f.sample_token) for f in shown.frames):
        print(f"note: {args.results} has no predictions for scene {scene}: ground truth only")
    if req.recording is not None:
        print(f"open the recording with: rerun {req.recording}")
    return 0
