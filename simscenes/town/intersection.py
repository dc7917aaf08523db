"""Four-way intersections and T-junctions (priority or signalised), randomised per town seed.

Construction frame: the junction centre at the origin, arm k points along angle k * 90 deg. For an arm
with outward unit u and left normal n, inbound lanes (heading -u) lie on the +n side and outbound
lanes on the -n side (right-hand traffic). Lane 0 is next to the centre line. The junction box is the
square |x|, |y| <= B with B = H + r_corner (H = half road width). A right turn from arm k leaves by arm
k+1 on an arc about the box corner B(u_k + u_{k+1}); a left turn leaves by arm k+3.
"""
from __future__ import annotations

import numpy as np

from simscenes.town.arms import GAP_M, STOP_GAP_M, ArmGeometry, arm_geometry
from simscenes.town.base import Frame2D, LaneGraphBuilder, arc_points, make_route, rect
from simscenes.town.scenery import RoadSide, marking, place_scenery
from simscenes.town.town import Town, finalize_routes


def _unit(k: int) -> tuple[np.ndarray, np.ndarray]:
    th = k * np.pi / 2
    u = np.array([np.cos(th), np.sin(th)])
    return u, np.array([-u[1], u[0]])


def build_junction(name: str, seed: int, arms: tuple[int, ...], kind: str) -> Town:
    """A 4-way (arms 0..3) or T (three arms) junction town from `seed`."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, len(arms), 17]))
    n_lanes = int(rng.choice([1, 2], p=[0.6, 0.4]))
    w = float(rng.uniform(3.2, 3.7))
    park = 2.4 if rng.random() < 0.85 else 0.0
    side_w = float(rng.uniform(2.8, 3.6))
    r_corner = float(rng.uniform(side_w + 1.5, side_w + 4.5))
    cw = float(rng.uniform(3.0, 4.0))
    length = float(rng.uniform(95.0, 125.0))
    signalised = bool(rng.random() < 0.5)
    frame = Frame2D(float(rng.uniform(-np.pi, np.pi)))
    H = n_lanes * w + park
    B = H + r_corner
    stop_along = B + GAP_M + cw + STOP_GAP_M
    a = [(i + 0.5) * w for i in range(n_lanes)]
    g = LaneGraphBuilder(frame)
    stop_s, clear_s = {}, {}

    for k in arms:  # approach and exit lanes
        u, n = _unit(k)
        for i in range(n_lanes):
            key = g.straight((f"o{k}", f"i{k}", i), length * u + a[i] * n, B * u + a[i] * n, w, "approach", k)
            stop_s[key] = length - stop_along
            key = g.straight((f"e{k}", f"f{k}", i), B * u - a[i] * n, length * u - a[i] * n, w, "exit", k)
            clear_s[key] = 0.0  # cells up to the box edge; the exit crosswalk is handled by car following
    for k in arms:  # same-direction neighbours (lane 0 is next to the centre line, i.e. leftmost)
        for i in range(n_lanes):
            for a_node, b_node in ((f"o{k}", f"i{k}"), (f"e{k}", f"f{k}")):
                info = g.lanes[(a_node, b_node, i)]
                info.left = (a_node, b_node, i - 1) if i > 0 else None
                info.right = (a_node, b_node, i + 1) if i + 1 < n_lanes else None
    keys = []
    for k in arms:  # junction connectors
        u, n = _unit(k)
        for turn, m in (("straight", (k + 2) % 4), ("right", (k + 1) % 4), ("left", (k + 3) % 4)):
            if m not in arms:
                continue
            um, nm = _unit(m)
            lanes_i = {"straight": range(n_lanes), "right": [n_lanes - 1], "left": [0]}[turn]
            for j, i in enumerate(lanes_i):
                q, e = B * u + a[i] * n, B * um - a[i] * nm
                key = (f"i{k}", f"e{m}", j)  # RoadNetwork ids count the lanes between two nodes
                if turn == "straight":
                    g.straight(key, q, e, w, "junction")
                else:
                    c = B * (u + um)
                    ph0 = float(np.arctan2(*(q - c)[::-1]))
                    ph1 = ph0 + (np.pi / 2 if turn == "left" else -np.pi / 2)
                    g.arc(key, c, float(np.linalg.norm(q - c)), ph0, ph1, w, "junction")
                keys.append(((f"o{k}", f"i{k}", i), key, (f"e{m}", f"f{m}", i)))
    routes = [make_route(g.lanes, ks) for ks in keys]

    geo = ArmGeometry()
    box_lo = -H if len(arms) == 3 and 3 not in arms else -B
    geo.roads.append(frame.p(np.array([[-B, box_lo], [B, box_lo], [B, B], [-B, B]])))
    for k in arms:
        geo.extend(arm_geometry(frame, _unit(k)[0], B, length, n_lanes, w, park, side_w, cw))
    crosswalks, sidewalks, roads, markings = geo.crosswalks, geo.sidewalks, geo.roads, geo.markings
    stop_lines, parking, sides = geo.stop_lines, geo.parking, geo.sides
    corners = [(k, (k + 1) % 4) for k in range(4) if k in arms and (k + 1) % 4 in arms]
    for k, m in corners:  # rounded kerbs at the box corners: a quarter annulus about B(u_k + u_m)
        u, n = _unit(k)
        um, _ = _unit(m)
        c = B * (u + um)
        ph0 = float(np.arctan2(*(-u * 0 - um)[::-1]))  # direction from the corner towards arm k's kerb
        outer = arc_points(c, r_corner, ph0, ph0 - np.pi / 2)
        inner = arc_points(c, r_corner - side_w, ph0 - np.pi / 2, ph0)
        sidewalks.append(frame.p(np.concatenate([outer, inner])))
    if len(arms) == 3:  # the straight kerb opposite the stem
        missing = ({0, 1, 2, 3} - set(arms)).pop()
        u, n = _unit(missing)
        sidewalks.append(frame.p(rect((H + side_w / 2) * u, n, B, side_w / 2)))
        markings.append(marking(frame.p([H * u + n * B, H * u - n * B]), dashed=False))
        sides.append(RoadSide(frame.p((H + side_w) * u - n * B), frame.v(n), frame.v(u), 2 * B))

    groups = None
    if signalised:
        groups = tuple(tuple(x for x in grp if x in arms) for grp in ((0, 2), (1, 3)))
    buildings, trees = place_scenery(rng, sides, roads + sidewalks)
    r = length + 25.0
    corners_g = frame.p(np.array([[-r, -r], [r, -r], [r, r], [-r, r]]))
    extent = (float(corners_g[:, 0].min()), float(corners_g[:, 1].min()),
              float(corners_g[:, 0].max()), float(corners_g[:, 1].max()))
    finalize_routes(g.lanes, routes, crosswalks, stop_s, clear_s)
    return Town(name=name, kind=kind, seed=seed, road_network=g.network, lanes=g.lanes, routes=routes,
                crosswalks=crosswalks, stop_s=stop_s, clear_s=clear_s, signal_groups=groups, parking=parking,
                road_polygons=roads, sidewalk_polygons=sidewalks, markings=markings, stop_lines=stop_lines,
                buildings=buildings, trees=trees, extent=extent)


def build_intersection(name: str, seed: int) -> Town:
    """A four-way intersection."""
    return build_junction(name, seed, (0, 1, 2, 3), "intersection")


def build_tjunction(name: str, seed: int) -> Town:
    """A T-junction: a through road (arms 0 and 2) and a stem (arm 1)."""
    return build_junction(name, seed, (0, 1, 2), "tjunction")
