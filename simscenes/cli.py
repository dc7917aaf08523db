"""`simscenes` command line: each subcommand lives in its own module with `add_arguments` and `run`."""
from __future__ import annotations

import argparse
import importlib
import sys

from simscenes.errors import UserError, disk_error_line
from vip3d.cli import package_version  # one distribution, one version

# subcommand -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS = {
    "generate": ("simscenes.commands.generate", "simulate, render and write a nuScenes-format dataset"),
    "merge": ("simscenes.commands.merge", "join the shards of `generate --shard I/N` into one dataset"),
    "validate": ("simscenes.commands.validate", "check a dataset: schema, references, files, values"),
    "stats": ("simscenes.commands.stats", "how much intent is readable from motion vs from cues"),
    "view": ("simscenes.commands.view", "write a rerun recording of one scene"),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `simscenes` console script."""
    return dispatch("simscenes", COMMANDS, argv)


def dispatch(prog: str, commands: dict[str, tuple[str, str]], argv: list[str] | None) -> int:
    """Parse `argv`, run the chosen subcommand and turn user errors into one clear line."""
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    chosen = next((a for a in argv if not a.startswith("-")), None)
    modules = {}
    for name, (module_name, help_text) in commands.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        # Only the chosen command's module is imported (torch and OpenGL are slow to load).
        if name == chosen:
            modules[name] = importlib.import_module(module_name)
            modules[name].add_arguments(p)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except KeyboardInterrupt:
        print(f"{prog} {args.command}: interrupted; nothing half-written is left behind", file=sys.stderr)
        return 130
    except UserError as err:
        print(f"{prog} {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a full or read-only disk: one line naming the file; any other OSError is a bug
        line = disk_error_line(err)
        if line is None:
            raise
        print(f"{prog} {args.command}: error: {line}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
