"""What a town is: a highway-env RoadNetwork plus the lane roles, routes, crosswalks and kerb spots
that agents need, and the static geometry the renderer draws.

Frames: global, x east, y north, metres. highway-env's lane classes are used unchanged; note that
their positive `lateral` is to the *left* of the lane direction in this y-up frame (highway-env's own
views draw y downwards, where it looks like "right"). Right-hand traffic: vehicles keep to the right
of the road centre line.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane
from highway_env.road.road import RoadNetwork

LaneKey = tuple[str, str, int]

POLYLINE_STEP_M = 1.0  # spacing of the dense route polylines used for geometry queries


@dataclass
class LaneInfo:
    """One lane of the town.

    Attributes:
        key: highway-env lane index (from node, to node, lane id).
        lane: the highway-env lane.
        role: "approach" (ends at a junction), "exit" (leaves one), "junction" (inside it) or "through".
        width: lane width [m].
        arm: the junction arm the lane belongs to (None inside the junction).
        left / right: neighbouring same-direction lane keys (lane changes), if any.
    """

    key: LaneKey
    lane: AbstractLane
    role: str
    width: float
    arm: int | None = None
    left: LaneKey | None = None
    right: LaneKey | None = None

    @property
    def length(self) -> float:
        """Lane length [m]."""
        return float(self.lane.length)

    def sample(self, step_m: float = POLYLINE_STEP_M) -> tuple[np.ndarray, np.ndarray]:
        """Centre line points (N, 2) and headings (N,) every `step_m` metres, both ends included."""
        n = max(2, int(np.ceil(self.length / step_m)) + 1)
        s = np.linspace(0.0, self.length, n)
        pts = np.array([self.lane.position(float(x), 0.0) for x in s])
        hdg = np.array([self.lane.heading_at(float(x)) for x in s])
        return pts, hdg


@dataclass
class Route:
    """A path through the lane graph, from an entry lane to an exit lane.

    Attributes:
        lanes: lane keys in driving order.
        intent: "straight", "left" or "right" (from the heading change; lane changes are separate).
        starts: (len(lanes) + 1,) arclength at which each lane starts [m]; the last entry is the length.
        stop_s: route arclength of the stop (or yield) line before the junction, None if no junction.
        decision_s: route arclength where this route's manoeuvre starts (first lane that differs from a
            route with another intent from the same entry lane); None if nothing to decide.
        junction_span: (s0, s1) arclengths that must be reserved to cross the junction, or None.
        crosswalks: (s0, s1, crosswalk index) spans where the route crosses a crosswalk.
        points: (M, 2) centre-line polyline every POLYLINE_STEP_M [m]; s: (M,) its arclengths.
    """

    lanes: tuple[LaneKey, ...]
    intent: str
    starts: np.ndarray
    stop_s: float | None = None
    decision_s: float | None = None
    junction_span: tuple[float, float] | None = None
    crosswalks: list[tuple[float, float, int]] = field(default_factory=list)
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lane_objs: tuple = ()
    starts_list: list = field(default_factory=list)  # `starts` as floats, for bisect

    @property
    def length(self) -> float:
        """Route length [m]."""
        return float(self.starts[-1])

    def lane_at(self, s: float) -> int:
        """Index into `lanes` of the lane holding route arclength s (clamped to the route)."""
        return min(max(bisect.bisect_right(self.starts_list, s) - 1, 0), len(self.lanes) - 1)

    def pose(self, s: float, lateral: float = 0.0) -> tuple[np.ndarray, float]:
        """Position (2,) and heading [rad] at route arclength s, `lateral` metres to the left."""
        i = self.lane_at(s)
        lane = self.lane_objs[i]
        ds = float(s - self.starts[i])
        return lane.position(ds, lateral), float(lane.heading_at(ds))


@dataclass
class Crosswalk:
    """A zebra crossing across one road.

    Attributes:
        polygon: (4, 2) rectangle; edge 0 -> 1 runs along the road (the stripes' direction).
        centre: (2,) centre of the crossing.
        across: (2,) unit vector from side 0 to side 1.
        along: (2,) unit vector along the road, pointing away from the junction.
        half_length: distance from the centre to each kerb [m].
        width: extent along the road [m].
        sidewalk_width: width of the sidewalks at both ends [m].
        traffic_from: (2, 2) for each side, unit vector pointing to where near-lane traffic comes from.
    """

    polygon: np.ndarray
    centre: np.ndarray
    across: np.ndarray
    along: np.ndarray
    half_length: float
    width: float
    sidewalk_width: float
    traffic_from: np.ndarray


@dataclass
class KerbSpot:
    """A parking or clutter slot on a parking strip: centre (2,), yaw [rad], free length [m]."""

    center: np.ndarray
    yaw: float
    length: float


class Frame2D:
    """Rigid transform from the town's construction frame to the global frame (rotation + shift)."""

    def __init__(self, rotation: float, origin: tuple[float, float] = (0.0, 0.0)):
        self.rotation = float(rotation)
        c, s = np.cos(rotation), np.sin(rotation)
        self.R = np.array([[c, -s], [s, c]])
        self.origin = np.asarray(origin, dtype=float)

    def p(self, xy) -> np.ndarray:
        """Point(s) (..., 2) into the global frame."""
        return np.asarray(xy, dtype=float) @ self.R.T + self.origin

    def v(self, xy) -> np.ndarray:
        """Direction vector(s) (..., 2) into the global frame."""
        return np.asarray(xy, dtype=float) @ self.R.T


class LaneGraphBuilder:
    """Adds lanes to a RoadNetwork in a rotated construction frame and records their roles."""

    def __init__(self, frame: Frame2D):
        self.frame = frame
        self.network = RoadNetwork()
        self.lanes: dict[LaneKey, LaneInfo] = {}  # insertion ordered: deterministic iteration

    def straight(self, key: LaneKey, p0, p1, width: float, role: str, arm: int | None = None) -> LaneKey:
        """A straight lane from p0 to p1 (construction frame)."""
        lane = StraightLane(self.frame.p(p0), self.frame.p(p1), width=width)
        return self._add(key, lane, role, width, arm)

    def arc(self, key: LaneKey, centre, radius: float, phase0: float, phase1: float, width: float,
            role: str, arm: int | None = None) -> LaneKey:
        """A circular lane from phase0 to phase1 [rad, construction frame]; phase1 > phase0 turns left."""
        rot = self.frame.rotation
        # highway-env: clockwise=True means the phase increases, i.e. counter-clockwise in a y-up frame.
        lane = CircularLane(self.frame.p(centre), radius, phase0 + rot, phase1 + rot,
                            clockwise=phase1 > phase0, width=width)
        return self._add(key, lane, role, width, arm)

    def _add(self, key, lane, role, width, arm) -> LaneKey:
        if key in self.lanes:
            raise ValueError(f"duplicate lane {key}")
        self.network.add_lane(key[0], key[1], lane)
        # RoadNetwork indexes lanes by position in its list: keep our ids equal to its ids.
        real_id = len(self.network.graph[key[0]][key[1]]) - 1
        if real_id != key[2]:
            raise ValueError(f"lane {key} added out of order (RoadNetwork id {real_id})")
        self.lanes[key] = LaneInfo(key, lane, role, width, arm)
        return key


def heading_change(lanes: dict[LaneKey, LaneInfo], keys) -> float:
    """Signed heading change from the start of the first lane to the end of the last [rad]."""
    first, last = lanes[keys[0]].lane, lanes[keys[-1]].lane
    d = last.heading_at(last.length) - first.heading_at(0.0)
    return float((d + np.pi) % (2 * np.pi) - np.pi)


def intent_of(lanes: dict[LaneKey, LaneInfo], keys) -> str:
    """"left" / "right" / "straight" from a route's heading change (like CARLA's route-based signal)."""
    d = heading_change(lanes, keys)
    if d > np.radians(45):
        return "left"
    if d < -np.radians(45):
        return "right"
    return "straight"


def make_route(lanes: dict[LaneKey, LaneInfo], keys, intent: str | None = None) -> Route:
    """A Route over `keys` with its dense polyline (junction and crosswalk spans filled in later)."""
    lengths = [lanes[k].length for k in keys]
    starts = np.concatenate([[0.0], np.cumsum(lengths)])
    pts, ss = [], []
    for k, s0 in zip(keys, starts[:-1]):
        p, _ = lanes[k].sample()
        seg_s = np.linspace(0.0, lanes[k].length, len(p)) + s0
        if pts:  # drop the duplicated joint
            p, seg_s = p[1:], seg_s[1:]
        pts.append(p)
        ss.append(seg_s)
    return Route(tuple(keys), intent or intent_of(lanes, keys), starts,
                 points=np.concatenate(pts), s=np.concatenate(ss), lane_objs=tuple(lanes[k].lane for k in keys),
                 starts_list=[float(x) for x in starts])


def rect(center, along, half_len: float, half_wid: float) -> np.ndarray:
    """(4, 2) rectangle around `center`, first edge along `along` (unit)."""
    a = np.asarray(along, dtype=float)
    n = np.array([-a[1], a[0]])
    c = np.asarray(center, dtype=float)
    return np.array([c - a * half_len - n * half_wid, c + a * half_len - n * half_wid,
                     c + a * half_len + n * half_wid, c - a * half_len + n * half_wid])


def arc_points(centre, radius: float, phase0: float, phase1: float, step_m: float = 1.0) -> np.ndarray:
    """(N, 2) points on a circle arc from phase0 to phase1."""
    n = max(2, int(np.ceil(abs(phase1 - phase0) * radius / step_m)) + 1)
    ph = np.linspace(phase0, phase1, n)
    return np.asarray(centre, dtype=float) + radius * np.stack([np.cos(ph), np.sin(ph)], axis=1)
