"""Checks that an output path can be written, made before the work that fills it (so that a bad
``--out`` is one line at the start, not a traceback after minutes of training or evaluation)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from vip3d.errors import UserError


def _file_in_the_way(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` (or ``path`` itself) when it is a file, else None."""
    for p in (path, *path.parents):
        if p.exists():  # False for anything under a file (ENOTDIR)
            return None if p.is_dir() else p
    return None


def _probe(folder: Path, flag: str, path: Path) -> None:
    """Create and delete a file in ``folder``: write permission, a read-only file system, a full inode table."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-test-", dir=folder)
        os.close(fd)
        os.unlink(tmp)
    except OSError as err:
        raise UserError(f"{flag} {path}: cannot write in {folder} ({err.strerror})") from None


def check_output_dir(path: Path, flag: str = "--out") -> None:
    """Create the folder ``path`` (and its parents) and check a file can be written in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path} is a file; give a folder")
    blocking = _file_in_the_way(path)
    if blocking is not None:
        raise UserError(f"{flag} {path}: {blocking} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{flag} {path}: cannot create the folder ({err.strerror})") from None
    _probe(path, flag, path)


def check_output_file(path: Path, flag: str = "--out") -> None:
    """Create the folder of the file ``path`` and check a file can be written there (an existing
    ``path`` is not touched)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{flag} {path} is a folder; give a file name")
    blocking = _file_in_the_way(path.parent)
    if blocking is not None:
        raise UserError(f"{flag} {path}: {blocking} is a file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"{flag} {path}: cannot create the folder {path.parent} ({err.strerror})") from None
    _probe(path.parent, flag, path)  # files are written to a temporary name and renamed over ``path``
