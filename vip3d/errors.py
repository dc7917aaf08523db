"""Errors that mean the user's input is wrong (printed as one line by the CLI, no traceback)."""


class UserError(Exception):
    """A mistake in the user's input or data: what is wrong, where, and how to fix it."""
