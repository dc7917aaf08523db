"""One module per `vip3d` subcommand, the dataset-version option both CLIs share, and --set."""
from __future__ import annotations

import argparse


class _DatasetVersion(argparse.Action):
    """Stores NAME; a bare old `--version` (no NAME) or two different names are one usage line."""

    def __call__(self, parser, namespace, values, option_string=None):
        if values is None:
            parser.error(f"{option_string} here names the dataset's table folder (now --dataset-version NAME); "
                         f"the program's version is `{parser.prog.split()[0]} --version`")
        earlier = getattr(namespace, self.dest)
        if earlier is not None and earlier != values:
            parser.error(f"two dataset versions given ({earlier} and {values}); give one --dataset-version")
        setattr(namespace, self.dest, values)


def add_dataset_version_argument(parser: argparse.ArgumentParser, help_text: str) -> None:
    """`--dataset-version NAME` (the table folder `NAME`, e.g. v1.0-mini) into `args.version`.

    `--version NAME`, its spelling before, still works but is hidden: the top-level `--version`
    prints the program's version, and one spelling should not mean both.
    """
    parser.add_argument("--dataset-version", dest="version", default=None, metavar="NAME", action=_DatasetVersion,
                        help=help_text)
    parser.add_argument("--version", dest="version", nargs="?", default=None, metavar="NAME",
                        action=_DatasetVersion, help=argparse.SUPPRESS)


SET_HELP = ("set one config field over the preset and --config, e.g. --set train.lr=2e-4 --set "
            "model.track_rules.birth_pass=separate (repeatable; the value is read as in a TOML file)")


def add_set_argument(parser, help_text: str = SET_HELP) -> None:
    """The ``--set KEY=VALUE`` flag of every command that takes ``--config`` (and of `vip3d predict`,
    for the track rules)."""
    parser.add_argument("--set", dest="set_items", action="append", default=[], metavar="KEY=VALUE", help=help_text)
