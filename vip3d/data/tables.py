"""Loading and indexing the nuScenes v1.0 JSON tables, with clear errors for bad datasets."""
from __future__ import annotations

import json
from pathlib import Path

from vip3d.errors import UserError

TABLES = ("scene", "sample", "sample_data", "sample_annotation", "instance", "category",
          "attribute", "visibility", "sensor", "calibrated_sensor", "ego_pose", "log", "map")
#: Fields vip3d reads, per table; a record without one is reported by name.
REQUIRED_FIELDS = {
    "scene": ("token", "name", "log_token", "first_sample_token"),
    "sample": ("token", "timestamp", "scene_token", "next"),
    "sample_data": ("token", "sample_token", "ego_pose_token", "calibrated_sensor_token",
                    "timestamp", "is_key_frame", "filename"),
    "sample_annotation": ("token", "sample_token", "instance_token", "translation", "size",
                          "rotation", "prev", "next"),
    "instance": ("token", "category_token"),
    "category": ("token", "name"),
    "attribute": ("token", "name"),
    "sensor": ("token", "channel"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "ego_pose": ("token", "translation", "rotation"),
    "log": ("token", "location"),
}


def find_version_dir(root: Path, version: str | None = None) -> Path:
    """The ``<root>/v1.0-*`` folder: the one named ``version``, or the only one there is."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"dataset root {root} is not a folder")
    if version is not None:
        path = root / version
        if not path.is_dir():
            raise UserError(f"dataset version folder {path} not found")
        return path
    found = sorted(p for p in root.glob("v1.0-*") if p.is_dir())
    if not found:
        raise UserError(f"no v1.0-* table folder under {root}: is it a nuScenes-layout dataset?")
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise UserError(f"several table folders under {root} ({names}): pass the version to use (--dataset-version NAME)")
    return found[0]


def load_table(meta_dir: Path, name: str) -> list[dict]:
    """One table as a list of records, checked for the fields vip3d reads."""
    path = meta_dir / f"{name}.json"
    if not path.is_file():
        raise UserError(f"nuScenes table {path} is missing")
    try:
        records = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"nuScenes table {path} is not valid JSON: {err}") from None
    if not isinstance(records, list):
        raise UserError(f"nuScenes table {path} must be a JSON list of records")
    required = REQUIRED_FIELDS.get(name, ("token",))
    for i, rec in enumerate(records):
        if not isinstance(rec, dict):
            raise UserError(f"{path}: record {i} is not an object")
        missing = [f for f in required if f not in rec]
        if missing:
            raise UserError(f"{path}: record {rec.get('token', i)} lacks field(s) {', '.join(missing)}")
    return records


def load_extension(meta_dir: Path, name: str) -> list | dict | None:
    """A ``simscenes_*.json`` extension file, or None when the dataset has none."""
    path = meta_dir / f"{name}.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"{path} is not valid JSON: {err}") from None


class TokenIndex:
    """token -> record for one table, raising a UserError that names the referrer when missing."""

    def __init__(self, table: str, records: list[dict]):
        self.table = table
        self.records = {r["token"]: r for r in records}

    def __contains__(self, token: str) -> bool:
        return token in self.records

    def __len__(self) -> int:
        return len(self.records)

    def get(self, token: str, referrer: str) -> dict:
        """The record of ``token``; ``referrer`` says who points at it (for the error)."""
        rec = self.records.get(token)
        if rec is None:
            raise UserError(f"{referrer} points at {self.table} token {token!r}, "
                            f"which is not in {self.table}.json (dangling token)")
        return rec
