"""Deterministic JSON text and crash-safe file writes (temp file + os.replace)."""
from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

from simscenes.errors import naming

_TEMP_NAME = re.compile(r"^\..+\.tmp(\d+)$")  # what atomic_write_bytes writes before its os.replace


def round_floats(obj, decimals: int):
    """Copy of a JSON-able structure with floats rounded (numpy scalars become Python numbers)."""
    if isinstance(obj, dict):
        return {k: round_floats(v, decimals) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [round_floats(v, decimals) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if hasattr(obj, "item") and not isinstance(obj, (int, float)):
        obj = obj.item()  # numpy scalar
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ValueError(f"non-finite number {obj} in a table")
        r = round(obj, decimals)
        return 0.0 if r == 0 else r  # no "-0.0": one spelling per value
    return obj


def dumps_table(records) -> bytes:
    """The bytes of a table file: nuScenes-like indented JSON, keys in insertion order, trailing newline."""
    return (json.dumps(records, indent=1, allow_nan=False, ensure_ascii=True) + "\n").encode("utf-8")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old file or the whole new one."""
    atomic_write_many({Path(path): data})


def atomic_write_many(files: dict[Path, bytes]) -> None:
    """Write several files so that each is either all old or all new, and, when a write fails (a full
    disk), all are old: every temp file is written first, then all are moved in.

    A failure removes the temp files and raises the OSError with the file's path in it.
    """
    temps = {}
    try:
        for path, data in files.items():
            path = Path(path)
            with naming(path):
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")  # see _TEMP_NAME
                temps[path] = tmp
                with open(tmp, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
    except BaseException:
        for tmp in temps.values():
            tmp.unlink(missing_ok=True)
        raise
    for path, tmp in temps.items():
        os.replace(tmp, path)


def atomic_write_json(path: Path, records) -> None:
    """Write a JSON table atomically (see `dumps_table`)."""
    atomic_write_bytes(path, dumps_table(records))


def process_alive(pid: int) -> bool:
    """Whether a process with this pid runs on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stray_temp_files(folder: Path) -> list[Path]:
    """Delete the temp files of interrupted atomic writes in `folder` whose writer is dead; returns them."""
    removed = []
    if not Path(folder).is_dir():
        return removed
    for path in sorted(Path(folder).iterdir()):
        m = _TEMP_NAME.match(path.name)
        if m and path.is_file() and (int(m.group(1)) == os.getpid() or not process_alive(int(m.group(1)))):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed
