"""One module per `vip3d` subcommand."""

SET_HELP = ("set one config field over the preset and --config, e.g. --set train.lr=2e-4 --set "
            "model.track_rules.birth_pass=separate (repeatable; the value is read as in a TOML file)")


def add_set_argument(parser) -> None:
    """The ``--set KEY=VALUE`` flag of every command that takes ``--config``."""
    parser.add_argument("--set", dest="set_items", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
