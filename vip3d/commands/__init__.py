"""One module per `vip3d` subcommand."""
