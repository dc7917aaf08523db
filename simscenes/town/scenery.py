"""Roadside scenery shared by all town kinds: kerb-side sidewalks, markings helpers, buildings, trees."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from renderers.types import Building, LaneMarking


@dataclass(frozen=True)
class RoadSide:
    """A straight stretch of roadside where scenery may stand (global frame).

    Attributes:
        origin: (2,) point on the outer sidewalk edge where the stretch starts [m].
        along: (2,) unit vector along the road.
        outward: (2,) unit vector pointing away from the road.
        length: usable length [m].
    """

    origin: np.ndarray
    along: np.ndarray
    outward: np.ndarray
    length: float


def marking(points, dashed: bool, color: str = "white", width_m: float = 0.15) -> LaneMarking:
    """A LaneMarking from (N, 2) points."""
    return LaneMarking(points=np.asarray(points, dtype=float), dashed=dashed, color=color, width_m=width_m)


def place_scenery(rng: np.random.Generator, sides: list[RoadSide], keep_out: list[np.ndarray],
                  tree_share: float = 0.6) -> tuple[list[Building], np.ndarray]:
    """Buildings and trees along `sides`, none within 0.5 m of a `keep_out` polygon (road, sidewalk).

    Returns the buildings and a (T, 3) array of tree x, y, height [m].
    """
    blocked = shapely.union_all([shapely.Polygon(p).buffer(0.5) for p in keep_out])
    buildings: list[Building] = []
    trees: list[tuple[float, float, float]] = []
    placed = []
    for side in sides:
        pos = float(rng.uniform(0.0, 4.0))
        while pos < side.length - 6.0:
            length = float(rng.uniform(8.0, 18.0))
            depth = float(rng.uniform(8.0, 14.0))
            setback = float(rng.uniform(2.5, 6.0))
            centre = side.origin + side.along * (pos + length / 2) + side.outward * (setback + depth / 2)
            yaw = float(np.arctan2(side.along[1], side.along[0]))
            fp = _box(centre, side.along, length, depth)
            poly = shapely.Polygon(fp)
            if not poly.intersects(blocked) and not any(poly.intersects(q) for q in placed):
                height = float(rng.uniform(5.0, 18.0))
                shade = float(rng.uniform(0.45, 0.85))
                tint = rng.uniform(-0.08, 0.08, 3)
                color = tuple(float(np.clip(shade + t, 0, 1)) for t in tint)
                buildings.append(Building(center=centre, size_lw=(length, depth), yaw=yaw, height=height,
                                          color=color))
                placed.append(poly.buffer(0.3))
            # a tree between the sidewalk and the building line, now and then
            if rng.random() < tree_share:
                tp = side.origin + side.along * (pos + float(rng.uniform(0, length))) + side.outward * 1.2
                pt = shapely.Point(tp).buffer(0.8)
                if not pt.intersects(blocked) and not any(pt.intersects(q) for q in placed):
                    trees.append((float(tp[0]), float(tp[1]), float(rng.uniform(4.0, 9.0))))
            pos += length + float(rng.uniform(2.0, 7.0))
    return buildings, np.array(trees, dtype=float).reshape(-1, 3)


def _box(centre, along, length: float, depth: float) -> np.ndarray:
    a = np.asarray(along, dtype=float)
    n = np.array([-a[1], a[0]])
    c = np.asarray(centre, dtype=float)
    hl, hd = length / 2, depth / 2
    return np.array([c - a * hl - n * hd, c + a * hl - n * hd, c + a * hl + n * hd, c - a * hl + n * hd])


def parking_slots(start, along, heading: float, length: float, slot_m: float = 6.5):
    """Centres (K, 2) of slots along a straight parking strip starting at `start` (centre line)."""
    k = int(length // slot_m)
    a = np.asarray(along, dtype=float)
    return [(np.asarray(start, dtype=float) + a * (slot_m * (i + 0.5)), heading) for i in range(k)]
