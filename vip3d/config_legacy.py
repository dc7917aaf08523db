"""Config keys of older versions, as checkpoints and experiment records wrote them (pure dicts).

``upgrade`` maps a stored config dict to this version's layout: a moved key goes to its new path
(``MOVED``); a deleted one (``RETIRED``: an option measured as no gain, or a setting that became a
module constant, results/settings.md lists them) is dropped when it holds the value the code now
always uses, and refused with a message naming it otherwise, since the run it describes can no
longer be reproduced. ``to_old_paths`` is the inverse of ``MOVED``, so that the experiment grid's
cell hashes (over ``changed_fields``) stay those of the cells already run.
"""
from __future__ import annotations

import copy

_RULES = ("birth_pass", "rule_score", "birth_score", "miss_score", "max_misses", "snap_radius_m",
          "miss_unsnapped", "merge_radius_m", "birth_suppress_m", "reid_radius_m", "reported_velocity")

#: old key path -> new key path
MOVED: dict[str, str] = {f"model.tracker.{k}": f"model.track_rules.{k}" for k in _RULES}

#: deleted key path -> the value this version always uses
RETIRED: dict[str, object] = {
    "model.head.grid_init": True,
    "model.head.pc_range": [-51.2, -51.2, -1.0, 51.2, 51.2, 3.0],
    "model.head.num_classes": 2,
    "model.head.dropout": 0.0,
    "model.head.learned_keypoints": 2,
    "model.tracker.snap_min_peak": 0.1,
    "model.tracker.motion_frames": 4,
    "model.tracker.motion_min_speed_mps": 0.5,
    "model.map.vector_features": 8,
    "model.map.global_layers": 1,
    "model.prediction.detach_pose": True,
    "data.classes": ["vehicle", "pedestrian"],
    "data.mean_rgb": [0.485, 0.456, 0.406],
    "data.std_rgb": [0.229, 0.224, 0.225],
    "train.history_frames": 0,
    "train.track_insert": 0.0,
    "train.loss.box_component_weights": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2],
    "train.loss.focal_alpha": 0.25,
    "train.loss.focal_gamma": 2.0,
    "train.loss.match_cls": 2.0,
    "train.loss.match_box": 0.25,
    "train.loss.quality_scale_m": 1.0,
}


def _flat(d: dict, prefix: str = "") -> dict[str, object]:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _nest(flat: dict[str, object]) -> dict:
    out: dict = {}
    for path, v in flat.items():
        *parents, leaf = path.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def _same(a, b) -> bool:
    """Equal as config values (lists and tuples alike; True is not 1)."""
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    return a == b


def upgrade(values: dict) -> dict:
    """``values`` (a stored config dict) in this version's key layout; ValueError for a deleted
    setting held at a value this version cannot run."""
    flat = _flat(copy.deepcopy(values))
    out = {}
    for path, v in flat.items():
        if path in RETIRED:
            if not _same(v, RETIRED[path]):
                raise ValueError(f"config key '{path}' = {v!r} was removed; this version always uses "
                                 f"{RETIRED[path]!r} (results/settings.md), so that run cannot be reproduced")
            continue
        out[MOVED.get(path, path)] = v
    return _nest(out)


def to_old_paths(values: dict) -> dict:
    """``values`` with the moved keys written at their old paths (the inverse of ``MOVED``)."""
    back = {new: old for old, new in MOVED.items()}
    return _nest({back.get(path, path): v for path, v in _flat(values).items()})
