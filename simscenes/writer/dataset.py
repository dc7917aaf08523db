"""Global tables from per-scene parts: the 13 nuScenes tables, the extensions, the map records.

Every table is written to a temporary file and moved into place with os.replace, so a reader (or
a crash) never sees half a table; all temporary files are written before any is moved in, so a full
disk leaves the old tables, all of them.
"""
from __future__ import annotations

import json
from pathlib import Path

from simscenes.writer.config import WriterConfig
from simscenes.writer.jsonio import dumps_table, round_floats
from simscenes.writer.map_mask import semantic_prior_mask
from simscenes.writer.scene_writer import SCENE_TABLES
from simscenes.writer.static_tables import attribute_table, category_table, sensor_table, visibility_table
from simscenes.writer.tokens import make_token
from vip3d.files import write_many_atomic

NUSCENES_TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor",
                   "ego_pose", "log", "scene", "sample", "sample_data", "sample_annotation", "map")
EXTENSION_TABLES = ("simscenes_cues", "simscenes_intents", "simscenes_splits", "simscenes_generator")


def map_filename(town_name: str) -> str:
    """Dataset-relative path of a town's semantic-prior PNG (nuScenes: maps/<token>.png)."""
    return f"maps/{make_token('map', town_name)}.png"


def split_scenes(scene_names: list[str], train_fraction: float, seed: int) -> dict[str, list[str]]:
    """Deterministic train/val split: scenes ordered by a seeded hash, the first share goes to val.

    With two or more scenes both splits get at least one scene.
    """
    n = len(scene_names)
    n_val = round(n * (1.0 - train_fraction))
    if n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    ordered = sorted(scene_names, key=lambda s: make_token("split", seed, s))
    val = set(ordered[:n_val])
    return {"train": [s for s in scene_names if s not in val], "val": [s for s in scene_names if s in val]}


def assemble_dataset(root: Path, version: str, scene_parts: list[dict], generator: dict,
                     cfg: WriterConfig, seed: int) -> dict[str, int]:
    """Write `<root>/<version>/*.json` from scene parts (in scene order); returns record counts.

    `generator` is the content of simscenes_generator.json. The maps/expansion files are expected to
    be in place already (each scene brings its town's map); each town's semantic-prior mask is
    rasterised from it (`simscenes.writer.map_mask`), its origin kept in the map record.
    """
    root = Path(root)
    tables: dict[str, list] = {t: [] for t in NUSCENES_TABLES + EXTENSION_TABLES[:2]}
    tables["category"] = category_table()
    tables["attribute"] = attribute_table()
    tables["visibility"] = visibility_table()
    tables["sensor"] = sensor_table()
    logs_by_town: dict[str, list[str]] = {}
    for part in scene_parts:
        for name in SCENE_TABLES:
            tables[name].extend(part["tables"][name])
        logs_by_town.setdefault(part["town_name"], []).append(part["log_token"])
    files = {}
    for town in sorted(logs_by_town):
        mask = semantic_prior_mask(json.loads((root / "maps" / "expansion" / f"{town}.json").read_bytes()))
        tables["map"].append({"category": "semantic_prior", "token": make_token("map", town),
                              "filename": map_filename(town), "log_tokens": logs_by_town[town],
                              "simscenes_mask_origin_m": list(mask.origin_xy_m)})
        files[root / map_filename(town)] = mask.png
    names = [p["scene_name"] for p in scene_parts]
    tables["simscenes_splits"] = split_scenes(names, cfg.train_fraction, seed)
    tables["simscenes_generator"] = generator
    table_dir = root / version
    for name, records in tables.items():
        files[table_dir / f"{name}.json"] = dumps_table(round_floats(records, cfg.float_decimals))
    write_many_atomic(files)
    return {name: len(records) for name, records in tables.items() if isinstance(records, list)}
