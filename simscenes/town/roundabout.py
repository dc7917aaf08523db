"""Single-lane roundabouts with 3 or 4 arms, circulating counter-clockwise (right-hand traffic).

Construction frame: ring centre at the origin, ring lane centre radius R. In an arm's frame (u out, n
left of u) the inbound lane runs at lateral +a and joins the ring on an entry arc of radius r_e
tangent to both: its centre C = (cx, a + r_e) with |C| = R + r_e, so cx = sqrt((R + r_e)^2 - (a + r_e)^2),
and the merge point lies on the ring at angle delta = atan2(a + r_e, cx) past the arm. The exit arc
is its mirror image (lateral -a, angle -delta). Ring lanes run between consecutive merge and diverge
points, so every route is inbound -> entry arc -> ring pieces -> exit arc -> outbound.
"""
from __future__ import annotations

import numpy as np

from simscenes.town.arms import GAP_M, STOP_GAP_M, ArmGeometry, arm_geometry
from simscenes.town.base import Frame2D, LaneGraphBuilder, arc_points, make_route
from simscenes.town.scenery import marking, place_scenery
from simscenes.town.town import Town, finalize_routes


def _ribbon(points: np.ndarray, half_w: float) -> np.ndarray:
    """Polygon (2N, 2) around a polyline, half_w to each side."""
    d = np.gradient(points, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return np.concatenate([points + nrm * half_w, (points - nrm * half_w)[::-1]])


def build_roundabout(name: str, seed: int) -> Town:
    """A roundabout town from `seed`."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 29]))
    n_arms = int(rng.choice([3, 4], p=[0.35, 0.65]))
    R = float(rng.uniform(13.0, 19.0))
    w_ring = float(rng.uniform(4.2, 4.8))
    w = float(rng.uniform(3.3, 3.7))
    r_e = float(rng.uniform(9.0, 13.0))
    park = 2.4 if rng.random() < 0.8 else 0.0
    side_w = float(rng.uniform(2.8, 3.6))
    cw = float(rng.uniform(3.0, 4.0))
    length = float(rng.uniform(95.0, 125.0))
    frame = Frame2D(float(rng.uniform(-np.pi, np.pi)))
    base = 2 * np.pi / n_arms
    thetas = [k * base + float(rng.uniform(-0.12, 0.12)) for k in range(n_arms)]
    a = w / 2
    cx = float(np.sqrt((R + r_e) ** 2 - (a + r_e) ** 2))
    delta = float(np.arctan2(a + r_e, cx))
    g = LaneGraphBuilder(frame)
    stop_s, clear_s = {}, {}
    geo = ArmGeometry()
    arc_pts = []
    for k, th in enumerate(thetas):
        u = np.array([np.cos(th), np.sin(th)])
        n = np.array([-u[1], u[0]])
        key = g.straight((f"o{k}", f"i{k}", 0), length * u + a * n, cx * u + a * n, w, "approach", k)
        stop_s[key] = (length - cx) - (GAP_M + cw + STOP_GAP_M)
        key = g.straight((f"x{k}", f"f{k}", 0), cx * u - a * n, length * u - a * n, w, "exit", k)
        clear_s[key] = 0.0
        c_in = cx * u + (a + r_e) * n
        g.arc((f"i{k}", f"rE{k}", 0), c_in, r_e, th - np.pi / 2, th + delta - np.pi, w, "junction")
        c_out = cx * u - (a + r_e) * n
        g.arc((f"rX{k}", f"x{k}", 0), c_out, r_e, th + np.pi - delta, th + np.pi / 2, w, "junction")
        arc_pts.append(arc_points(c_in, r_e, th - np.pi / 2, th + delta - np.pi))
        arc_pts.append(arc_points(c_out, r_e, th + np.pi - delta, th + np.pi / 2))
        geo.extend(arm_geometry(frame, u, cx, length, 1, w, park, side_w, cw))
    for k, th in enumerate(thetas):  # ring: diverge X_k -> merge E_k -> diverge X_{k+1}
        nxt = thetas[(k + 1) % n_arms] + (2 * np.pi if k == n_arms - 1 else 0.0)
        g.arc((f"rX{k}", f"rE{k}", 0), (0.0, 0.0), R, th - delta, th + delta, w_ring, "junction")
        g.arc((f"rE{k}", f"rX{(k + 1) % n_arms}", 0), (0.0, 0.0), R, th + delta, nxt - delta, w_ring, "junction")
    routes = []
    for k in range(n_arms):
        ring = [(f"rE{k}", f"rX{(k + 1) % n_arms}", 0)]
        for step in range(1, n_arms):
            m = (k + step) % n_arms
            keys = [(f"o{k}", f"i{k}", 0), (f"i{k}", f"rE{k}", 0)] + ring + [(f"rX{m}", f"x{m}", 0), (f"x{m}", f"f{m}", 0)]
            routes.append(make_route(g.lanes, keys))
            ring = ring + [(f"rX{m}", f"rE{m}", 0), (f"rE{m}", f"rX{(m + 1) % n_arms}", 0)]

    ring_outer = arc_points((0, 0), R + w_ring / 2 + 0.3, 0.0, 2 * np.pi)[:-1]
    island = arc_points((0, 0), R - w_ring / 2, 0.0, 2 * np.pi)[:-1]
    roads = [frame.p(ring_outer)] + [frame.p(_ribbon(p, w / 2 + 0.3)) for p in arc_pts] + geo.roads
    sidewalks = [frame.p(island)] + geo.sidewalks
    markings = geo.markings + [marking(frame.p(np.concatenate([ring_outer, ring_outer[:1]])), dashed=False),
                               marking(frame.p(np.concatenate([island, island[:1]])) , dashed=False)]
    buildings, trees = place_scenery(rng, geo.sides, roads + sidewalks)
    r = length + 25.0
    corners_g = frame.p(np.array([[-r, -r], [r, -r], [r, r], [-r, r]]))
    extent = (float(corners_g[:, 0].min()), float(corners_g[:, 1].min()),
              float(corners_g[:, 0].max()), float(corners_g[:, 1].max()))
    finalize_routes(g.lanes, routes, geo.crosswalks, stop_s, clear_s)
    return Town(name=name, kind="roundabout", seed=seed, road_network=g.network, lanes=g.lanes, routes=routes,
                crosswalks=geo.crosswalks, stop_s=stop_s, clear_s=clear_s, parking=geo.parking,
                road_polygons=roads, sidewalk_polygons=sidewalks, markings=markings, stop_lines=geo.stop_lines,
                buildings=buildings, trees=trees, extent=extent)
