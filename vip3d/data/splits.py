"""Which scenes are train and which are val.

In order of preference:
1. ``simscenes_splits.json`` beside the tables (SimScenes datasets);
2. the devkit's official nuScenes split lists, when nuscenes-devkit is installed (an optional
   dependency) and every scene of the dataset is in them (real nuScenes: mini_train/mini_val for
   v1.0-mini, train/val for v1.0-trainval);
3. otherwise a deterministic fallback: scenes sorted by name, the last 20% (at least one when
   there are two or more scenes) are val, the rest train; a warning says so.
"""
from __future__ import annotations

import math
import warnings

from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.tables import load_extension
from vip3d.errors import UserError

SPLIT_NAMES = ("train", "val")


def _official_splits(version: str, names: set[str]) -> dict[str, list[str]] | None:
    """The devkit's split lists for ``version``, if the devkit is importable and they cover ``names``."""
    try:
        from nuscenes.utils.splits import create_splits_scenes  # optional dependency
    except Exception:  # noqa: BLE001 - any import failure means "not available"
        return None
    official = create_splits_scenes(verbose=False)
    prefix = "mini_" if version.endswith("mini") else ""
    out = {s: [n for n in official.get(prefix + s, []) if n in names] for s in SPLIT_NAMES}
    if set(out["train"]) | set(out["val"]) != names:
        return None
    return out


def fallback_splits(scene_names: list[str]) -> dict[str, list[str]]:
    """Deterministic 80/20 split: sorted names, the last ceil(20%) (>= 1 if n >= 2) are val."""
    names = sorted(scene_names)
    n_val = 0 if len(names) < 2 else max(1, math.ceil(0.2 * len(names)))
    return {"train": names[: len(names) - n_val], "val": names[len(names) - n_val:]}


def resolve_splits(reader: NuScenesReader) -> dict[str, list[str]]:
    """{"train": [scene names], "val": [scene names]} for the reader's dataset (see module doc)."""
    names = reader.scene_names()
    ext = load_extension(reader.meta_dir, "simscenes_splits")
    path = reader.meta_dir / "simscenes_splits.json"
    if ext is not None:
        if not isinstance(ext, dict) or any(not isinstance(v, list) for v in ext.values()):
            raise UserError(f"{path}: expected {{\"train\": [scene names], \"val\": [scene names]}}")
        unknown = [n for v in ext.values() for n in v if n not in reader.scene_by_name]
        if unknown:
            raise UserError(f"{path}: scene {unknown[0]!r} is not in scene.json")
        return {s: list(ext.get(s, [])) for s in list(SPLIT_NAMES) + [k for k in ext if k not in SPLIT_NAMES]}
    official = _official_splits(reader.version, set(names))
    if official is not None:
        return official
    warnings.warn(f"{reader.meta_dir}: no simscenes_splits.json and not an official nuScenes split; "
                  "using the last 20% of scenes by name as val", stacklevel=2)
    return fallback_splits(names)


def split_scene_names(reader: NuScenesReader, split: str) -> list[str]:
    """Scene names of ``split`` ("train", "val", "all", or any key of simscenes_splits.json)."""
    if split == "all":
        return reader.scene_names()
    splits = resolve_splits(reader)
    if split not in splits:
        raise UserError(f"unknown split {split!r} for {reader.root}; choose from "
                        f"{', '.join(sorted(splits) + ['all'])}")
    return splits[split]


def nonempty_split(reader: NuScenesReader, split: str, purpose: str) -> list[str]:
    """``split_scene_names``, but a split without a sample is a UserError (no table of zeros)."""
    names = split_scene_names(reader, split)
    if not sum(len(reader.scene(n).sample_tokens) for n in names):
        total = len(reader.scene_names())
        raise UserError(f"{reader.root}: split {split!r} has no samples ({len(names)} of its {total} scene(s) "
                        f"are in it), nothing to {purpose}; choose another --split, or generate 2 or more "
                        "scenes so that val gets one")
    return names
