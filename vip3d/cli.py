"""`vip3d` command line: each subcommand lives in its own module with `add_arguments` and `run`."""
from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import sys

from vip3d.errors import UserError, disk_error_line

# subcommand -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS = {
    "train": ("vip3d.commands.train", "train ViP3D on a nuScenes-format dataset"),
    "predict": ("vip3d.commands.predict", "run a checkpoint online over a split and write results JSON"),
    "eval": ("vip3d.commands.eval", "EPA, minADE/minFDE/MR, AMOTA/IDS and mAP of a results file"),
    "experiments": ("vip3d.commands.experiments", "train and evaluate the paper's tables and the cue ablation"),
    "probe": ("vip3d.commands.probe", "linear probes of the cues and intents on the agent queries of matched tracks"),
    "visualize": ("vip3d.commands.visualize", "rerun recording and pictures of predictions vs ground truth"),
    "export-weights": ("vip3d.commands.export_weights", "write a perception run's weights (for --init) with its sha256"),
}



def package_version() -> str:
    """The installed distribution's version (the source tree's when it is not installed)."""
    try:
        return importlib.metadata.version("simscenes-vip3d")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"

def main(argv: list[str] | None = None) -> int:
    """Entry point of the `vip3d` console script."""
    parser = argparse.ArgumentParser(prog="vip3d")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    chosen = next((a for a in argv if not a.startswith("-")), None)
    modules = {}
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:  # import only the chosen command (torch is slow to load)
            modules[name] = importlib.import_module(module_name)
            modules[name].add_arguments(p)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except KeyboardInterrupt:
        print(f"vip3d {args.command}: interrupted; the last checkpoint is kept", file=sys.stderr)
        return 130
    except UserError as err:
        print(f"vip3d {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a full or read-only disk: one line naming the file; any other OSError is a bug
        line = disk_error_line(err)
        if line is None:
            raise
        print(f"vip3d {args.command}: error: {line}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
