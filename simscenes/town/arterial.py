"""A straight multi-lane arterial (2 or 3 lanes each way) with mid-block crosswalks.

Construction frame: the road runs along x from -L/2 to L/2. Eastbound lanes (heading +x) lie at
y = -(i + 0.5) w, westbound at y = +(i + 0.5) w, lane i = 0 next to the centre line. For both
directions lane i - 1 is the left neighbour and lane i + 1 the right one; lane changes move between
them (simscenes.agents.lane_change).
"""
from __future__ import annotations

import numpy as np

from simscenes.town.arms import ArmGeometry, arm_geometry
from simscenes.town.base import Crosswalk, Frame2D, LaneGraphBuilder, make_route, rect
from simscenes.town.scenery import marking, place_scenery
from simscenes.town.town import Town, finalize_routes


def build_arterial(name: str, seed: int) -> Town:
    """An arterial town from `seed`."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 41]))
    n_lanes = int(rng.choice([2, 3], p=[0.6, 0.4]))
    w = float(rng.uniform(3.2, 3.7))
    park = 2.4 if rng.random() < 0.8 else 0.0
    side_w = float(rng.uniform(2.8, 3.6))
    cw = float(rng.uniform(3.0, 4.0))
    L = float(rng.uniform(320.0, 380.0))
    frame = Frame2D(float(rng.uniform(-np.pi, np.pi)))
    H = n_lanes * w + park
    g = LaneGraphBuilder(frame)
    keys = {}
    for i in range(n_lanes):
        y = (i + 0.5) * w
        keys["e", i] = g.straight(("aW", "aE", i), (-L / 2, -y), (L / 2, -y), w, "through")
    for i in range(n_lanes):
        y = (i + 0.5) * w
        keys["w", i] = g.straight(("bE", "bW", i), (L / 2, y), (-L / 2, y), w, "through")
    for (d, i), key in keys.items():
        info = g.lanes[key]
        info.left = keys.get((d, i - 1))
        info.right = keys.get((d, i + 1))
    routes = [make_route(g.lanes, [k], "straight") for k in keys.values()]

    u = np.array([1.0, 0.0])
    geo: ArmGeometry = arm_geometry(frame, u, -L / 2, L / 2, n_lanes, w, park, side_w, cw, with_crossing=False)
    n_cross = int(rng.integers(2, 4))
    xs: list[float] = []
    for x in rng.uniform(-L / 3, L / 3, 12).tolist():  # spread out, at least 45 m apart
        if len(xs) < n_cross and all(abs(x - o) > 45.0 for o in xs):
            xs.append(float(x))
    xs.sort()
    crosswalks = []
    for x in xs:
        c = np.array([x, 0.0])
        crosswalks.append(Crosswalk(polygon=frame.p(rect(c, u, cw / 2, H)), centre=frame.p(c), across=frame.v([0, 1]),
                                    along=frame.v(u), half_length=H, width=cw, sidewalk_width=side_w,
                                    traffic_from=np.stack([frame.v(-u), frame.v(u)])))
        for sgn in (1, -1):  # stop lines 1 m before the crossing, for each direction
            sl = frame.p([(x + sgn * (cw / 2 + 1.0), 0.0), (x + sgn * (cw / 2 + 1.0), sgn * n_lanes * w)])
            geo.stop_lines.append(sl)
            geo.markings.append(marking(sl, dashed=False, width_m=0.4))
    # no parking next to a crosswalk
    cw_x = np.array(xs)
    parking = [p for p in geo.parking
               if np.min(np.abs((frame.R.T @ (p.center - frame.origin))[0] - cw_x)) > cw / 2 + 10.0]
    buildings, trees = place_scenery(rng, geo.sides, geo.roads + geo.sidewalks)
    r = L / 2 + 25.0
    corners_g = frame.p(np.array([[-r, -r], [r, -r], [r, r], [-r, r]]))
    extent = (float(corners_g[:, 0].min()), float(corners_g[:, 1].min()),
              float(corners_g[:, 0].max()), float(corners_g[:, 1].max()))
    finalize_routes(g.lanes, routes, crosswalks, {}, {})
    return Town(name=name, kind="arterial", seed=seed, road_network=g.network, lanes=g.lanes, routes=routes,
                crosswalks=crosswalks, stop_s={}, clear_s={}, parking=parking, road_polygons=geo.roads,
                sidewalk_polygons=geo.sidewalks, markings=geo.markings, stop_lines=geo.stop_lines,
                buildings=buildings, trees=trees, extent=extent)
