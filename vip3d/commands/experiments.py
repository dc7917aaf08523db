"""`vip3d experiments --preset cpu-small --data DIR --out results/`: the paper's tables, resumable."""
from __future__ import annotations

import argparse
from pathlib import Path

from vip3d.commands import add_set_argument
from vip3d.config import FRAME_HEADINGS
from vip3d.errors import UserError
from vip3d.experiments.options import PRESETS, GridOptions


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of `vip3d experiments`."""
    p.add_argument("--preset", default="cpu-small", choices=sorted(PRESETS), help="grid sizes (default cpu-small)")
    p.add_argument("--data", required=True, type=Path, help="dataset root (cues shown)")
    p.add_argument("--data-hidden", type=Path, default=None,
                   help="the same scenes generated with `simscenes generate --hide-cues` (cue ablation)")
    p.add_argument("--out", required=True, type=Path, help="results folder (tables.md, experiments.json, cells/)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                   help="training seeds whose cells run (default 0 1 2); the tables also gather the finished cells "
                        "of the seeds already in --out's tables (remove its experiments.json to start them anew)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="steps of each ViP3D training and its schedule's length (default: the preset's); "
                        "unlike --max-minutes, the same model on any host")
    p.add_argument("--max-minutes", type=float, default=None, help="wall-clock limit of each ViP3D training [min]")
    p.add_argument("--eval-future-steps", type=int, default=12, help="prediction horizon evaluated (default 12)")
    p.add_argument("--only", nargs="*", default=None, help="run only cells whose name contains one of these")
    p.add_argument("--predictors-only", action="store_true",
                   help="only train the traditional pipeline's trajectory predictors (on GT trajectories of the "
                        "train split); same as --only predictor/gt-")
    p.add_argument("--threads", type=int, default=1,
                   help="CPU threads of torch in every cell (default 1; 2 only on an otherwise idle 2-core machine)")
    p.add_argument("--frame-heading", choices=FRAME_HEADINGS, default="box",
                   help="heading of the traditional pipelines' predictor frames: each box's yaw (default) or each "
                        "track's direction of motion where it moved (as `vip3d predict --frame-heading`)")
    p.add_argument("--config", type=Path, default=None,
                   help="JSON or TOML file of ViP3D config fields over the model preset for every model of the grid "
                        "(as `vip3d train --config`; the variants still set the decoder and frame); its cells are "
                        "other cells: give it its own --out")
    add_set_argument(p)
    p.add_argument("--init", default="shipped",
                   help="perception weights every ViP3D model starts from: 'shipped' (default: the preset's, "
                        "weights/perception-cpu-small-cues.pt for cpu-small; other presets have none and train from "
                        "scratch), a weights / checkpoint file, or 'none' (from scratch, as results/steps2400 was trained)")
    p.add_argument("--init-no-cues", default="shipped",
                   help="perception weights trained as --init's but without cue supervision, the start of the "
                        "'ViP3D, no-cue perception' row: 'shipped' (default: weights/perception-cpu-small.pt for "
                        "cpu-small), a file, or 'none' (that row is not run)")
    p.add_argument("--feature-cache", type=Path, default=None, metavar="DIR",
                   help="freeze the backbone and FPN of every fine-tuned model and detector (needs --init weights) "
                        "and read their features from DIR, computed the first time a frame is seen (as `vip3d "
                        "train --feature-cache`; about 3.7x fewer seconds per step here): other cells than a full "
                        "fine-tuning, so give it its own --out")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local: every cell in this process, in order (default); ray: cells as Ray tasks as soon as "
                        "what they read is done (--out and the datasets on storage every node sees)")
    p.add_argument("--address", default=None, help="with --executor ray: the cluster to join (default: a local Ray)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--dry-run", action="store_true",
                   help="list the cells done, to run, and blocked by a missing checkpoint; run and write nothing")
    p.add_argument("--reproduce-lost", action="store_true",
                   help="where a cell to run needs a checkpoint or predictor that a finished cell wrote and that is "
                        "not here, retrain that cell aside and put the file back if the retrain repeats it bit for bit "
                        "(same weights, or same steps and loss; step budgets and the same threads repeat); else block, naming "
                        "the readers of the old draw to remove, unless no finished cell read that file (then the "
                        "retrain, kept, replaces it)")


def weights_option(flag: str, value: str, shipped: Path | None) -> Path | None:
    """The weights file of a --init-like option: 'shipped' (``shipped``: None where the preset has none),
    'none', or a file that must exist."""
    path = None if value == "none" else shipped if value == "shipped" else Path(value)
    if path is not None and not path.is_file():
        raise UserError(f"{flag} {path}: perception weights not found (pass a file, or {flag} none)")
    return path


def run(args: argparse.Namespace) -> int:
    """Run or resume the grid; print where the tables are."""
    # torch loads with these: here, `vip3d experiments --help` stays fast
    from vip3d.experiments.grid import format_plan, run_experiments
    from vip3d.experiments.ray_executor import check_ray_installed
    from vip3d.feature_cache import check_frozen
    from vip3d.weights import SHIPPED_PERCEPTION, SHIPPED_PERCEPTION_NO_CUES

    if args.threads < 1:
        raise UserError(f"--threads must be >= 1, got {args.threads}")
    if args.max_steps is not None and args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")
    if args.address is not None and args.executor != "ray":
        raise UserError("--address is the Ray cluster to join: give it with --executor ray")
    if args.executor == "ray":
        check_ray_installed()
    init = weights_option("--init", args.init, SHIPPED_PERCEPTION.get(args.preset))
    init_no_cues = weights_option("--init-no-cues", args.init_no_cues, SHIPPED_PERCEPTION_NO_CUES.get(args.preset))
    if args.feature_cache is not None:
        if init is None:
            raise UserError("--feature-cache freezes the backbone and FPN of the perception weights the models "
                            f"start from, and this grid trains from scratch (--init {args.init}): give --init WEIGHTS")
        check_frozen(args.feature_cache, pretrained=True)  # a folder, not a file
    report = run_experiments(GridOptions(preset=args.preset, data=args.data, out=args.out, init=init, init_no_cues=init_no_cues,
                                         data_hidden=args.data_hidden, seeds=tuple(args.seeds),
                                         max_minutes=args.max_minutes, max_steps=args.max_steps,
                                         eval_future_steps=args.eval_future_steps,
                                         only=("predictor/gt-",) if args.predictors_only
                                         else None if args.only is None else tuple(args.only),
                                         progress=not args.no_progress, threads=args.threads,
                                         frame_heading=args.frame_heading, config=args.config, set_items=tuple(args.set_items),
                                         dry_run=args.dry_run, reproduce_lost=args.reproduce_lost,
                                         executor=args.executor, address=args.address,
                                         feature_cache=args.feature_cache))
    if args.dry_run:
        print(format_plan(report["cells"]))
        return 0
    failed = sum(1 for c in report["cells"].values() if c.get("status") == "failed")
    print(f"wrote {args.out / 'tables.md'} and {args.out / 'experiments.json'} "
          f"({len(report['cells'])} cells, {failed} failed)")
    return 0
