"""Errors that mean the user's input is wrong (printed as one line by the CLI, no traceback)."""


class UserError(Exception):
    """A mistake in the user's input or data: what is wrong, where, and how to fix it."""


class NonFiniteError(UserError):
    """A loss, gradient, input or matching cost became NaN / inf: training stops, the last good
    checkpoint stays (a diverging run: lower train.lr)."""
