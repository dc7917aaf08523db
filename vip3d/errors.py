"""Errors that mean the user's input is wrong (printed as one line by the CLI, no traceback), and
the one line for a full or read-only disk."""
from __future__ import annotations

import contextlib
import errno


class UserError(Exception):
    """A mistake in the user's input or data: what is wrong, where, and how to fix it."""


class NonFiniteError(UserError):
    """A loss, gradient, input or matching cost became NaN / inf: training stops, the last good
    checkpoint stays (a diverging run: lower train.lr)."""


# A write that fails for want of space or on a read-only file system is not a bug: the CLI turns it
# into one line naming the file (`disk_error_line`); `naming(path)` gives an OSError raised by a plain
# write (which carries no file name) the path it was writing.
DISK_ERRNOS = {errno.ENOSPC: "free some space", errno.EDQUOT: "free some space (disk quota)",
               errno.EFBIG: "the file is too large for this file system",
               errno.EROFS: "the file system is read-only; use another folder"}


def disk_error_line(err: OSError, kept: str = "what was finished is kept") -> str | None:
    """One line for a full or read-only disk (None for any other OSError)."""
    if err.errno not in DISK_ERRNOS:
        return None
    where = err.filename if err.filename is not None else "a file"
    return f"cannot write {where}: {err.strerror} ({DISK_ERRNOS[err.errno]}, then run the same command again; {kept})"


@contextlib.contextmanager
def naming(path):
    """Re-raise an OSError raised inside the block with ``path`` as its file name, if it has none."""
    try:
        yield
    except OSError as err:
        if err.filename is None:
            err.filename = str(path)
        raise


def first_line(err: Exception) -> str:
    """The first sentence of an exception's message (torch's run on for lines), else its type's name."""
    text = str(err).strip()
    return text.splitlines()[0].split(". ")[0].strip() if text else type(err).__name__
