"""A small hand-made town and agent set, for the renderer's tests, benchmark and previews.

A 4-way intersection of two 2+2-lane roads (3.5 m lanes) centred on the origin, with sidewalks,
dashed dividers, solid yellow centre lines, zebra crossings on all four arms, 20 buildings and
trees. It is not the simulator's town (simscenes builds those); it only has to look like one.
"""
from __future__ import annotations

import numpy as np

from renderers.types import AgentKind, AgentVisual, Building, LampState, LaneMarking, StaticWorld

LANE_M = 3.5
HALF_ROAD_M = 2 * LANE_M  # two lanes each way
ARM_M = 90.0  # how far each arm extends from the centre
WALK_M = 3.0  # sidewalk width


def _rect(x0, y0, x1, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def sample_town(n_buildings: int = 20, seed: int = 0) -> StaticWorld:
    """The sample intersection town."""
    rng = np.random.default_rng(seed)
    r, a = HALF_ROAD_M, ARM_M
    roads = [_rect(-a, -r, a, r), _rect(-r, -a, r, -r), _rect(-r, r, r, a)]
    walks = []
    for sx in (1, -1):
        for sy in (1, -1):
            # L-shaped corner block sidewalks, as two rectangles per corner.
            x0, x1 = sorted((sx * r, sx * (r + WALK_M)))
            y0, y1 = sorted((sy * r, sy * a))
            walks.append(_rect(x0, y0, x1, y1))
            x0, x1 = sorted((sx * (r + WALK_M), sx * a))
            y0, y1 = sorted((sy * r, sy * (r + WALK_M)))
            walks.append(_rect(x0, y0, x1, y1))
    marks = []
    cw = 4.0  # crosswalk depth [m]
    stop = r + cw + 1.0
    for sign in (1, -1):
        marks.append(LaneMarking(np.array([[sign * stop, 0.0], [sign * a, 0.0]]), dashed=False, color="yellow"))
        marks.append(LaneMarking(np.array([[0.0, sign * stop], [0.0, sign * a]]), dashed=False, color="yellow"))
        for off in (LANE_M, -LANE_M):
            marks.append(LaneMarking(np.array([[sign * stop, off], [sign * a, off]]), dashed=True))
            marks.append(LaneMarking(np.array([[off, sign * stop], [off, sign * a]]), dashed=True))
        for edge in (r - 0.3, -(r - 0.3)):
            marks.append(LaneMarking(np.array([[sign * stop, edge], [sign * a, edge]]), dashed=False))
            marks.append(LaneMarking(np.array([[edge, sign * stop], [edge, sign * a]]), dashed=False))
    crosswalks = []
    for sign in (1, -1):
        x0, x1 = sorted((sign * (r + 0.5), sign * (r + 0.5 + cw)))
        crosswalks.append(np.array([[x0, -r], [x1, -r], [x1, r], [x0, r]]))  # stripes along x, across y
        y0, y1 = sorted((sign * (r + 0.5), sign * (r + 0.5 + cw)))
        crosswalks.append(np.array([[-r, y0], [-r, y1], [r, y1], [r, y0]]))
    buildings = []
    for i in range(n_buildings):
        quadrant = i % 4
        sx, sy = (1 if quadrant in (0, 3) else -1), (1 if quadrant < 2 else -1)
        along = 18.0 + (i // 4) * 14.0
        length, width = rng.uniform(8, 12), rng.uniform(8, 12)
        if i % 2:
            centre = (sx * along, sy * (r + WALK_M + 2.0 + width / 2))
        else:
            centre = (sx * (r + WALK_M + 2.0 + width / 2), sy * along)
        color = tuple(rng.uniform(0.45, 0.8, 3) * np.array([1.0, 0.95, 0.9]))
        buildings.append(Building(np.array(centre), (length, width), 0.0, float(rng.uniform(6, 20)), color))
    trees = []
    for t in np.arange(-80.0, 81.0, 16.0):
        if abs(t) > r + WALK_M + 2:
            for side in (1, -1):
                trees.append((t, side * (r + WALK_M + 1.0), rng.uniform(4, 7)))
                trees.append((side * (r + WALK_M + 1.0), t + 8.0, rng.uniform(4, 7)))
    return StaticWorld(road_polygons=roads, sidewalk_polygons=walks, lane_markings=marks,
                       crosswalks=crosswalks, buildings=buildings, trees=np.array(trees),
                       ground_extent=(-150.0, -150.0, 150.0, 150.0))


SIZES = {
    AgentKind.CAR: (1.9, 4.6, 1.6),
    AgentKind.PARKED_CAR: (1.85, 4.4, 1.5),
    AgentKind.TRUCK: (2.5, 8.0, 3.2),
    AgentKind.BUS: (2.7, 11.5, 3.3),
    AgentKind.BICYCLE: (0.6, 1.8, 1.7),
    AgentKind.PEDESTRIAN: (0.67, 0.73, 1.76),
    AgentKind.CONE: (0.4, 0.4, 0.7),
    AgentKind.BARRIER: (0.5, 2.0, 1.0),
}

COLORS = [(0.7, 0.05, 0.05), (0.05, 0.2, 0.6), (0.8, 0.8, 0.8), (0.1, 0.1, 0.1), (0.2, 0.45, 0.2), (0.8, 0.6, 0.1)]


def make_agent(instance_id: int, kind: AgentKind, x: float, y: float, yaw: float, **kw) -> AgentVisual:
    """An agent of `kind` with its standard size, standing on flat ground at (x, y)."""
    w, l, h = SIZES[kind]
    return AgentVisual(instance_id=instance_id, kind=kind, size_wlh=np.array([w, l, h]),
                       translation=np.array([x, y, h / 2]), yaw=yaw,
                       color=kw.pop("color", COLORS[instance_id % len(COLORS)]), **kw)


def sample_agents(n: int = 40, seed: int = 0) -> list[AgentVisual]:
    """`n` agents on the sample town's lanes and sidewalks, a mix of all kinds, random lamps."""
    rng = np.random.default_rng(seed)
    kinds = [AgentKind.CAR] * 5 + [AgentKind.TRUCK, AgentKind.BUS, AgentKind.PEDESTRIAN, AgentKind.PEDESTRIAN,
                                   AgentKind.PARKED_CAR, AgentKind.CONE, AgentKind.BICYCLE, AgentKind.BARRIER]
    agents = []
    for i in range(n):
        kind = kinds[i % len(kinds)]
        lane = rng.choice([-1.5, -0.5, 0.5, 1.5]) * LANE_M
        along = rng.uniform(-70, 70)
        if kind in (AgentKind.PEDESTRIAN, AgentKind.CONE):
            lane = np.sign(lane) * (HALF_ROAD_M + WALK_M / 2)
        x, y, yaw = (along, lane, 0.0 if lane < 0 else np.pi) if i % 2 else (lane, along, np.pi / 2 if lane > 0 else -np.pi / 2)
        lamps = LampState(left_indicator_lit=bool(rng.random() < 0.3), right_indicator_lit=bool(rng.random() < 0.3),
                          brake_lit=bool(rng.random() < 0.4))
        agents.append(make_agent(i + 1, kind, x, y, yaw, lamps=lamps, head_yaw=float(rng.uniform(-1, 1))))
    return agents
