"""`simscenes merge OUT PART...`: join the shards of `simscenes generate --shard I/N` into one dataset.

Each part holds its scenes' files and table parts (`.simscenes/scenes/<scene>.json`) and a manifest
with the configuration hash and `{"shard": {"index", "count", "scenes"}}`. The parts must share one
configuration and one shard count, and together hold every shard exactly once; then their files are
copied into OUT (each file atomically, the table parts last), OUT gets the manifest of an unsharded
run and the global tables are assembled as `simscenes generate` assembles them. So OUT is byte for
byte the dataset one `simscenes generate` run writes, and resumable like one: a merge that was
interrupted is finished by running it again.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from simscenes import run_safety
from simscenes.errors import UserError
from simscenes.generate import STATE_DIR, config_hash, scene_name, write_tables
from simscenes.writer.jsonio import atomic_write_json
from vip3d.files import atomic_path


def _read_part(part: Path) -> dict:
    """A part's manifest, checked to be a finished shard (UserError naming the part otherwise)."""
    manifest = part / STATE_DIR / "manifest.json"
    if not manifest.is_file():
        raise UserError(f"{part} is not a simscenes shard ({manifest} is missing)")
    try:
        record = json.loads(manifest.read_text())
    except (OSError, ValueError) as err:
        raise UserError(f"{manifest}: unreadable manifest ({err})") from None
    if "shard" not in record:
        raise UserError(f"{part} is a whole dataset, not a shard of `simscenes generate --shard I/N`")
    shard = record["shard"]
    digest = record["config_hash"]
    for i in range(shard["index"], shard["scenes"], shard["count"]):
        path = part / STATE_DIR / "scenes" / f"{scene_name(i)}.json"
        try:
            finished = json.loads(path.read_text()).get("config_hash") == digest
        except (OSError, ValueError):
            finished = False
        if not finished:
            raise UserError(f"{part}: shard {shard['index']}/{shard['count']} is unfinished ({scene_name(i)} is "
                            "missing); rerun its `simscenes generate --shard` command")
    return record


def _check_parts(parts: list[Path], records: list[dict]) -> None:
    """One configuration, one shard count and total, every shard exactly once."""
    first, first_part = records[0], parts[0]
    for part, rec in zip(parts[1:], records[1:]):
        if rec["config_hash"] != first["config_hash"]:
            diff = sorted(k for k in set(rec["config"]) | set(first["config"])
                          if rec["config"].get(k) != first["config"].get(k))
            raise UserError(f"{part} and {first_part} were generated with different configurations "
                            f"(differ in: {', '.join(diff) or 'config hash'})")
        if (rec["shard"]["count"], rec["shard"]["scenes"]) != (first["shard"]["count"], first["shard"]["scenes"]):
            raise UserError(f"{part} is a shard of {rec['shard']['count']} of {rec['shard']['scenes']} scenes, "
                            f"{first_part} of {first['shard']['count']} of {first['shard']['scenes']}")
    seen: dict[int, Path] = {}
    for part, rec in zip(parts, records):
        index = rec["shard"]["index"]
        if index in seen:
            raise UserError(f"{part} and {seen[index]} are both shard {index}/{rec['shard']['count']} (overlapping parts)")
        seen[index] = part
    count = first["shard"]["count"]
    missing = [f"{i}/{count}" for i in range(count) if i not in seen]
    if missing:
        raise UserError(f"shard(s) {', '.join(missing)} missing; give every part of the dataset")


def _part_files(part: Path) -> list[Path]:
    """A part's dataset files (relative), without its state folder."""
    return sorted(p.relative_to(part) for p in part.rglob("*")
                  if p.is_file() and p.relative_to(part).parts[0] != STATE_DIR)


def _copy(src: Path, dst: Path) -> None:
    """Copy a file so that a reader (or a crash) sees the old file or the whole new one."""
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def merge_shards(out: Path, parts: list[Path]) -> dict[str, int]:
    """Join shard folders into the dataset `out` (new, empty, or an unfinished merge); record counts."""
    out, parts = Path(out), [Path(p) for p in parts]
    if not parts:
        raise UserError("give the shard folders to merge")
    if any(p.resolve() == out.resolve() for p in parts):
        raise UserError(f"{out} is one of the parts; merge into a new folder")
    records = [_read_part(p) for p in parts]
    _check_parts(parts, records)
    record = records[0]["config"]
    digest = config_hash(record)
    manifest = out / STATE_DIR / "manifest.json"
    if out.exists() and not out.is_dir():
        raise UserError(f"{out} is a file; give a folder")
    if manifest.is_file():
        try:
            old = json.loads(manifest.read_text())
        except (OSError, ValueError):
            old = {}
        if old.get("config_hash") != digest or "shard" in old:
            raise UserError(f"{out} holds another dataset; merge into a new or empty folder")
    elif out.exists() and any(out.iterdir()):
        raise UserError(f"{out} is not empty; merge into a new or empty folder")
    # Files two parts share (a town's map) must agree; scene files are disjoint by name.
    owner: dict[Path, Path] = {}
    for part in parts:
        for rel in _part_files(part):
            if rel in owner and (owner[rel] / rel).read_bytes() != (part / rel).read_bytes():
                raise UserError(f"{owner[rel]} and {part} hold different {rel}")
            owner.setdefault(rel, part)
    # The lock a generate run takes: no generate writes into the merge meanwhile (and the merged
    # tree holds the same lock file as one run's).
    with run_safety.DatasetLock(out / STATE_DIR, out):
        try:
            atomic_write_json(manifest, {"config_hash": digest, "config": record})
            for rel, part in sorted(owner.items()):
                _copy(part / rel, out / rel)
            # The table parts last: their presence marks a scene finished, as in `simscenes generate`.
            for part in parts:
                for src in sorted((part / STATE_DIR / "scenes").glob("scene-*.json")):
                    _copy(src, out / STATE_DIR / "scenes" / src.name)
        except OSError as err:
            raise UserError(f"{out}: cannot write {err.filename or out} ({err.strerror})") from None
        return write_tables(out, record, records[0]["shard"]["scenes"])
