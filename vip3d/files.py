"""Crash-safe file writes, the one copy the project uses (vip3d and simscenes alike).

A file is written beside its target under a temporary name, ``.NAME.tmpPID``, flushed to disk
(fsync) and moved over the target with ``os.replace``: a reader, a crash or a full disk sees the old
file or the whole new one, never half of one. A temporary file that a killed writer left behind is
known by its name (``TEMP_NAME``: simscenes removes those whose writer is dead).

    with atomic_path(path) as tmp:        # any writer that takes a path (torch.save, PIL, a sink)
        torch.save(payload, tmp)
    write_json_atomic(path, {"a": 1})     # json.dumps(obj), as text
"""
from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Iterator
from pathlib import Path

from vip3d.errors import naming

TEMP_NAME = re.compile(r"^\..+\.tmp(\d+)$")  # what atomic_path writes before its os.replace


def temp_path(path: Path | str) -> Path:
    """The temporary file this process writes before moving it onto ``path``."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def _write_synced(tmp: Path, data: bytes) -> None:
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` to write; on a clean exit it is synced and moved onto ``path``,
    on any error removed (the old file stays). The folder is made; an OSError names ``path``."""
    path = Path(path)
    tmp = temp_path(path)
    try:
        with naming(path):
            path.parent.mkdir(parents=True, exist_ok=True)
            yield tmp
            fd = os.open(tmp, os.O_RDONLY)  # what the writer wrote reaches the disk before the rename
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def write_many_atomic(files: dict[Path, bytes]) -> None:
    """Write several files so that each is all old or all new and, when a write fails (a full disk),
    all stay old: every temporary file is written and synced first, then all are moved in."""
    temps = {Path(path): temp_path(path) for path in files}
    try:
        for (path, tmp), data in zip(temps.items(), files.values()):
            with naming(path):
                path.parent.mkdir(parents=True, exist_ok=True)
                _write_synced(tmp, data)
    except BaseException:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        raise
    for path, tmp in temps.items():
        os.replace(tmp, path)


def write_bytes_atomic(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    write_many_atomic({Path(path): data})


def write_text_atomic(path: Path | str, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path | str, obj) -> None:
    """Write ``json.dumps(obj)`` to ``path`` atomically."""
    write_text_atomic(path, json.dumps(obj))
