"""Deterministic JSON text, its crash-safe write (vip3d.files) and the cleanup of a killed writer's temp files."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

from vip3d.files import TEMP_NAME, write_bytes_atomic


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


def atomic_write_json(path: Path, records) -> None:
    """Write a JSON table atomically (see `dumps_table`; vip3d.files.write_bytes_atomic)."""
    write_bytes_atomic(path, dumps_table(records))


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
        m = TEMP_NAME.match(path.name)
        if m and path.is_file() and (int(m.group(1)) == os.getpid() or not process_alive(int(m.group(1)))):
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed
