"""`simscenes generate --out DIR --scenes N --seed S [--preset P] [--hide-cues] [--cue-scale S] [--workers W]
[--shard I/N] [--executor local|ray [--address ADDR]]`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vip3d.commands import add_dataset_version_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `simscenes generate`."""
    parser.add_argument("--out", required=True, type=Path, help="dataset root folder (created; resumable)")
    parser.add_argument("--scenes", required=True, type=int, help="number of scenes")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--preset", default="mini", help="world preset: mini, small, default (default mini)")
    parser.add_argument("--hide-cues", action="store_true",
                        help="render with cues hidden (lamps dark, heads fixed); behaviour unchanged")
    parser.add_argument("--cue-scale", type=float, default=1.0,
                        help="scale of the cue lamps (indicators, brake and tail lights) and pedestrians' "
                             "heads about their own centres, to sweep cue visibility (default 1: realistic)")
    parser.add_argument("--workers", type=int, default=1, help="processes, each with its own renderer")
    add_dataset_version_argument(parser, "table folder v1.0-NAME (default: the preset name)")
    parser.add_argument("--keyframes", type=int, default=None,
                        help="keyframes per scene instead of the preset's (shorter scenes)")
    parser.add_argument("--camera-scale", type=float, default=0.25,
                        help="image size as a share of nuScenes' 1600x900 (default 0.25: 400x225)")
    parser.add_argument("--shard", type=_shard, default=None, metavar="I/N",
                        help="write only scenes i with i %% N == I, a part for `simscenes merge`")
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="local: this process or a pool of --workers (default); ray: every scene a Ray task")
    parser.add_argument("--address", default=None,
                        help="with --executor ray: the cluster to join (default: a local Ray instance)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _shard(text: str) -> tuple[int, int]:
    """`I/N` as (I, N); argparse turns the error into one line and exit 2."""
    index, _, count = text.partition("/")
    try:
        return int(index), int(count)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not I/N (e.g. 0/4)") from None


def run(args: argparse.Namespace) -> int:
    """Generate or resume the dataset and print a one-line summary."""
    # here: keeps `simscenes generate --help` fast
    from simscenes.generate import GenerateConfig, generate_dataset, keyframe_override

    overrides = keyframe_override(args.preset, args.keyframes) if args.keyframes is not None else ()
    cfg = GenerateConfig(out_dir=args.out, scenes=args.scenes, seed=args.seed, preset=args.preset,
                         hide_cues=args.hide_cues, workers=args.workers, version=args.version,
                         rig_scale=args.camera_scale, cue_scale=args.cue_scale, world_overrides=overrides,
                         progress=not args.no_progress, shard=args.shard, executor=args.executor,
                         address=args.address)
    summary = generate_dataset(cfg)
    if cfg.shard is not None:
        print(f"{summary['root']}: shard {cfg.shard[0]}/{cfg.shard[1]}, {len(cfg.indices)} of {cfg.scenes} scenes "
              f"({len(summary['generated'])} generated, {summary['skipped']} already there); "
              "join the shards with `simscenes merge`")
        return 0
    c = summary["counts"]
    print(f"{summary['root']}/{summary['version']}: {c['scene']} scenes, {c['sample']} samples, "
          f"{c['sample_annotation']} annotations ({len(summary['generated'])} generated, "
          f"{summary['skipped']} already there)")
    empty = [name for name in ("train", "val") if summary["splits"].get(name) == 0]
    if empty:
        print(f"simscenes generate: note: with {c['scene']} scene(s) the {' and '.join(empty)} split is empty "
              "(2 or more scenes give both splits one); vip3d eval, predict and experiments will refuse it",
              file=sys.stderr)
    return 0
