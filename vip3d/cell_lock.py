"""A lock per cell of `vip3d experiments`: ``running.pid`` in the cell's directory while a process
computes it, so that two runs over one ``--out`` (two seeds side by side, or a rerun started while
the first still runs) never compute one cell at once. A lock whose process is gone is stale and is
taken over, so a killed run never blocks the next one. One machine: the pid is checked with
``os.kill(pid, 0)``."""
from __future__ import annotations

import os
import time
from pathlib import Path

LOCK = "running.pid"  # in a cell directory while a process computes it (or retrains it aside)


def holder_of(cell_dir: Path) -> int | None:
    """The pid of a live process other than this one that holds ``cell_dir``'s lock, else None. A
    lock still empty (its holder between creating and writing it) counts as held for a minute."""
    lock = Path(cell_dir) / LOCK
    try:
        text, age = lock.read_text().strip(), time.time() - lock.stat().st_mtime
    except OSError:
        return None
    if not text:
        return -1 if age < 60 else None
    try:
        pid = int(text)
    except ValueError:
        return None
    if pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None  # its process is gone (killed, or a session's end): stale
    except PermissionError:
        pass  # alive, another user's
    return pid


def claim(cell_dir: Path) -> int | None:
    """Take ``cell_dir``'s lock for this process: None when taken, else the live holder's pid. A
    stale lock (its process gone) is taken over, so a killed run never blocks the next one."""
    cell_dir = Path(cell_dir)
    cell_dir.mkdir(parents=True, exist_ok=True)
    lock = cell_dir / LOCK
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            if (holder := holder_of(cell_dir)) is not None:
                return holder
            lock.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return None
    return holder_of(cell_dir) or -1


def release(cell_dir: Path) -> None:
    """Drop this process's lock on ``cell_dir`` (not another's)."""
    lock = Path(cell_dir) / LOCK
    try:
        if lock.read_text().strip() == str(os.getpid()):
            lock.unlink()
    except OSError:
        pass
