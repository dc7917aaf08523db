"""Errors that mean the user's input is wrong (printed as one line by the CLI, no traceback), and
the one line for a full or read-only disk (vip3d's: `simscenes` may read `vip3d`, never the reverse)."""
from __future__ import annotations

from vip3d.errors import DISK_ERRNOS, disk_error_line, naming  # noqa: F401  (re-exported for simscenes)


class UserError(Exception):
    """A mistake in the user's input or data: what is wrong, where, and how to fix it."""
