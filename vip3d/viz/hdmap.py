"""The HD-map layers a picture draws, read from a map-expansion JSON (`maps/expansion/<town>.json`).

Lane centrelines come from `arcline_path_3` (discretised by `vip3d.data.maps`, the model's own
reading, so the pictures show what the model is given); crosswalks, walkways and the drivable
area from their polygons. Everything is in the global frame, metres.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vip3d.data.maps import discretize_lane
from vip3d.errors import UserError

RESOLUTION_M = 1.0  # spacing of the points drawn along lane centrelines


@dataclass(frozen=True)
class MapView:
    """Polylines of one town's map, global frame [m].

    Attributes:
        location: town name (the map file's stem, `log.location`).
        lanes: centrelines of `lane` records, each (N, 2).
        lane_connectors: centrelines of `lane_connector` records (through junctions), each (N, 2).
        crosswalks: closed outlines of `ped_crossing` polygons, each (N + 1, 2).
        walkways: closed outlines of `walkway` polygons, each (N + 1, 2).
        drivable: closed outlines of the `drivable_area` polygons, each (N + 1, 2).
    """

    location: str
    lanes: list[np.ndarray] = field(default_factory=list)
    lane_connectors: list[np.ndarray] = field(default_factory=list)
    crosswalks: list[np.ndarray] = field(default_factory=list)
    walkways: list[np.ndarray] = field(default_factory=list)
    drivable: list[np.ndarray] = field(default_factory=list)


def _closed(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points, points[:1]]) if len(points) else points


def load_map(path: Path) -> MapView:
    """Read one map-expansion JSON into polylines; a broken file is a one-line `UserError`."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise UserError(f"{path}: cannot read the HD map ({err})") from None
    try:
        nodes = {n["token"]: (float(n["x"]), float(n["y"])) for n in data.get("node", [])}
        polygons = {
            p["token"]: np.array([nodes[t] for t in p["exterior_node_tokens"]], dtype=np.float64)
            for p in data.get("polygon", [])
        }
        arclines = data.get("arcline_path_3", {})

        def centreline(record: dict) -> np.ndarray | None:
            paths = arclines.get(record["token"])
            if not paths:
                return None
            return discretize_lane(paths, RESOLUTION_M)

        lanes = [c for c in (centreline(r) for r in data.get("lane", [])) if c is not None]
        connectors = [c for c in (centreline(r) for r in data.get("lane_connector", [])) if c is not None]
        crosswalks = [_closed(polygons[r["polygon_token"]]) for r in data.get("ped_crossing", [])]
        walkways = [_closed(polygons[r["polygon_token"]]) for r in data.get("walkway", [])]
        drivable = [
            _closed(polygons[t]) for r in data.get("drivable_area", []) for t in r.get("polygon_tokens", [])
        ]
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"{path}: malformed HD map record ({type(err).__name__}: {err})") from None
    return MapView(Path(path).stem, lanes, connectors, crosswalks, walkways, drivable)
