"""Reading a written `.rrd` back for tests: rerun's own verifier and a per-entity table of row sizes."""
from __future__ import annotations

import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

from rerun.chunk import RrdReader


def rerun_cli() -> str:
    """The `rerun` executable of this environment (beside the interpreter, else on PATH)."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else (shutil.which("rerun") or "rerun")


def verify(path: Path) -> subprocess.CompletedProcess:
    """`rerun rrd verify PATH` (loads every chunk with the current rerun and checks the footer)."""
    return subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True,
                          timeout=120, env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"})


def entity_rows(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> component column -> values per row, rows sorted by keyframe (static rows first)."""
    rows: dict[str, list] = defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        frames = batch.column("keyframe").to_pylist() if "keyframe" in names else [-1] * batch.num_rows
        cols = {n: batch.column(n).to_pylist() for n in names if ":" in n}
        for i, k in enumerate(frames):
            rows[chunk.entity_path].append((k, {n: v[i] for n, v in cols.items()}))
    out: dict[str, dict[str, list]] = {}
    for entity, items in rows.items():
        items.sort(key=lambda kv: kv[0])
        table: dict[str, list] = defaultdict(list)
        for _, comps in items:
            for n, v in comps.items():
                table[n].append(v)
        out[entity] = dict(table)
    return out


def logged_as(path: Path) -> dict[str, dict[str, set[str]]]:
    """entity path -> component column -> {"static"} / {"temporal"} / both: how its rows were logged."""
    out: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for chunk in RrdReader(path).stream().to_chunks():
        kind = "static" if chunk.is_static else "temporal"
        for name in chunk.to_record_batch().schema.names:
            if ":" in name:
                out[chunk.entity_path][name].add(kind)
    return out


def counts(rows: dict[str, dict[str, list]], entity: str, component: str) -> list[int]:
    """Number of instances of `component` in each row of `entity` (e.g. boxes per keyframe)."""
    return [len(v) if v is not None else 0 for v in rows[entity][component]]
