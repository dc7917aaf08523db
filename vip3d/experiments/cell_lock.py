"""A lock per cell of `vip3d experiments`, so that two runs over one ``--out`` (two seeds side by
side, or a rerun started while the first still runs) never compute one cell at once: an exclusive
``flock`` on ``running.pid`` in the cell's directory, which holds the holder's pid for the message.
The kernel drops the lock when its process ends, however it ends, so a killed run never blocks the
next one and a reused pid never fakes a holder. One machine (flock is not shared over NFS)."""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK = "running.pid"  # in a cell directory while a process computes it (or retrains it aside)

_held: dict[str, int] = {}  # cell dir -> the open, locked file of this process


def _pid(fd: int) -> int:
    try:
        return int(os.pread(fd, 32, 0).decode().strip() or 0)
    except (OSError, ValueError):
        return 0  # its holder between locking and writing


def claim(cell_dir: Path) -> int | None:
    """Lock ``cell_dir`` for this process: None when locked, else the holder's pid (0: not yet written)."""
    cell_dir = Path(cell_dir)
    cell_dir.mkdir(parents=True, exist_ok=True)
    path = cell_dir / LOCK
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _pid(fd)
            os.close(fd)
            return holder
        try:  # locked; but a releaser may have unlinked this file meanwhile: lock the one at the path
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    _held[str(cell_dir)] = fd
    return None


def holder_of(cell_dir: Path) -> int | None:
    """The pid of another process that holds ``cell_dir``'s lock (0: not yet written), else None."""
    path = Path(cell_dir) / LOCK
    if str(cell_dir) in _held:
        return None
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # a probe: closing the file drops it
        return None
    except BlockingIOError:
        return _pid(fd)
    finally:
        os.close(fd)


def release(cell_dir: Path) -> None:
    """Drop this process's lock on ``cell_dir`` and its file (nothing when it holds none)."""
    fd = _held.pop(str(cell_dir), None)
    if fd is not None:
        (Path(cell_dir) / LOCK).unlink(missing_ok=True)
        os.close(fd)
