"""The Town: lane graph, routes, crosswalks, kerb slots and static geometry of one map."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from highway_env.road.road import RoadNetwork

from renderers.types import Building, LaneMarking, StaticWorld
from simscenes.town.base import Crosswalk, KerbSpot, LaneInfo, LaneKey, Route


@dataclass
class Town:
    """One map: a lane graph on highway-env's RoadNetwork plus what agents and renderer need.

    Attributes:
        name: map name, e.g. "simtown-intersection-0" (the dataset's log.location).
        kind: "intersection", "tjunction", "roundabout" or "arterial".
        seed: the town seed it was built from.
        road_network: highway-env RoadNetwork holding every lane.
        lanes: lane key -> LaneInfo, in construction order.
        routes: every entry-to-exit route (arterial: one per lane and direction).
        crosswalks: zebra crossings.
        stop_s: approach lane key -> lane arclength of its stop / yield line [m].
        clear_s: exit lane key -> lane arclength a vehicle must pass to be clear of the junction [m].
        signal_groups: for a signalised junction, tuples of arms that have green together; None
            for priority (first come, first served) control.
        signal_cycle_s: (green, all-red) durations [s] of each signal phase.
        parking: slots for parked cars and clutter along kerbs.
        road_polygons / sidewalk_polygons / markings / buildings / trees: static geometry.
        stop_lines: (2, 2) segments, painted and exported to the HD map.
        extent: (xmin, ymin, xmax, ymax) of the map [m].
    """

    name: str
    kind: str
    seed: int
    road_network: RoadNetwork
    lanes: dict[LaneKey, LaneInfo]
    routes: list[Route]
    crosswalks: list[Crosswalk]
    stop_s: dict[LaneKey, float]
    clear_s: dict[LaneKey, float]
    signal_groups: tuple[tuple[int, ...], ...] | None = None
    signal_cycle_s: tuple[float, float] = (12.0, 2.0)
    parking: list[KerbSpot] = field(default_factory=list)
    road_polygons: list[np.ndarray] = field(default_factory=list)
    sidewalk_polygons: list[np.ndarray] = field(default_factory=list)
    markings: list[LaneMarking] = field(default_factory=list)
    stop_lines: list[np.ndarray] = field(default_factory=list)
    buildings: list[Building] = field(default_factory=list)
    trees: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    extent: tuple[float, float, float, float] = (-150.0, -150.0, 150.0, 150.0)

    def routes_from(self, entry: LaneKey) -> list[Route]:
        """Routes starting on lane `entry`, in a fixed order."""
        return [r for r in self.routes if r.lanes[0] == entry]

    @property
    def entry_lanes(self) -> list[LaneKey]:
        """First lanes of routes, each once, in route order."""
        seen: list[LaneKey] = []
        for r in self.routes:
            if r.lanes[0] not in seen:
                seen.append(r.lanes[0])
        return seen

    def green(self, arm: int | None, t_s: float) -> bool:
        """Whether an approach on `arm` may enter the junction at time t_s (always, if unsignalised)."""
        if self.signal_groups is None or arm is None:
            return True
        green_s, red_s = self.signal_cycle_s
        period = green_s + red_s
        phase = int(t_s // period) % len(self.signal_groups)
        in_green = (t_s % period) < green_s
        return in_green and arm in self.signal_groups[phase]

    def static_world(self) -> StaticWorld:
        """The static geometry for the renderer."""
        return StaticWorld(road_polygons=list(self.road_polygons), sidewalk_polygons=list(self.sidewalk_polygons),
                           lane_markings=list(self.markings), crosswalks=[c.polygon for c in self.crosswalks],
                           buildings=list(self.buildings), trees=self.trees.copy(), ground_extent=self.extent)


def finalize_routes(lanes: dict[LaneKey, LaneInfo], routes: list[Route], crosswalks: list[Crosswalk],
                    stop_s: dict[LaneKey, float], clear_s: dict[LaneKey, float]) -> list[Route]:
    """Fill in each route's stop line, junction span, decision point and crosswalk spans."""
    cw_polys = [shapely.Polygon(c.polygon) for c in crosswalks]
    for r in routes:
        if r.lanes[0] in stop_s:
            r.stop_s = float(stop_s[r.lanes[0]])
        junction_idx = [i for i, k in enumerate(r.lanes) if lanes[k].role == "junction"]
        if junction_idx and r.stop_s is not None:
            after = junction_idx[-1] + 1
            end = r.starts[after] + (clear_s.get(r.lanes[after], 0.0) if after < len(r.lanes) else 0.0)
            r.junction_span = (r.stop_s, float(end))
        others = [o for o in routes if o.lanes[0] == r.lanes[0] and o.intent != r.intent]
        if others:
            first_diff = min(next(i for i in range(len(r.lanes)) if i >= len(o.lanes) or o.lanes[i] != r.lanes[i])
                             for o in others)
            r.decision_s = float(r.starts[first_diff])
        line = shapely.LineString(r.points)
        for ci, poly in enumerate(cw_polys):
            inter = line.intersection(poly)
            if inter.is_empty:
                continue
            coords = np.array([c for g in getattr(inter, "geoms", [inter]) for c in g.coords])
            s_vals = np.array([line.project(shapely.Point(c)) for c in coords])
            r.crosswalks.append((float(s_vals.min()), float(s_vals.max()), ci))
        r.crosswalks.sort()
    return routes
