"""One module per `simscenes` subcommand."""
