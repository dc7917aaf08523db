"""Export a Town as an HD map in the nuScenes map-expansion schema (version 1.3).

The layers and keys are the ones nuscenes-devkit's NuScenesMap reads (map_api.py, arcline_path_utils.py):
geometric layers node / line / polygon; polygon layers drivable_area, road_segment, road_block, lane,
lane_connector, ped_crossing, walkway, stop_line, carpark_area; line layers road_divider,
lane_divider, traffic_light; plus connectivity, arcline_path_3 and canvas_edge.

Lanes inside a junction are exported as lane_connectors, the others as lanes. Each lane's centre
line is one arcline path: a straight lane is shape "LSR" with segment lengths (0, L, 0); an arc of
radius r turning left is "LSL" with (r |dphi|, 0, 0), turning right "RSR". Tokens are md5 hashes of
(town, layer, index), so the same town always gives the same file.
"""
from __future__ import annotations

import hashlib

import numpy as np
from highway_env.road.lane import CircularLane, StraightLane

from simscenes.town.base import LaneInfo
from simscenes.town.town import Town

MAP_VERSION = "1.3"


class _MapBuilder:
    def __init__(self, town_name: str):
        self.town = town_name
        self.layers: dict[str, list] = {k: [] for k in (
            "node", "line", "polygon", "drivable_area", "road_segment", "road_block", "lane", "lane_connector",
            "ped_crossing", "walkway", "stop_line", "carpark_area", "road_divider", "lane_divider", "traffic_light")}
        self.counts: dict[str, int] = {}

    def token(self, layer: str) -> str:
        i = self.counts.get(layer, 0)
        self.counts[layer] = i + 1
        return hashlib.md5(f"{self.town}/{layer}/{i}".encode()).hexdigest()

    def node(self, xy) -> str:
        t = self.token("node")
        self.layers["node"].append({"token": t, "x": float(xy[0]), "y": float(xy[1])})
        return t

    def polygon(self, pts: np.ndarray) -> str:
        t = self.token("polygon")
        nodes = [self.node(p) for p in np.asarray(pts)]
        self.layers["polygon"].append({"token": t, "exterior_node_tokens": nodes, "holes": []})
        return t

    def line(self, pts: np.ndarray) -> tuple[str, list[str]]:
        t = self.token("line")
        nodes = [self.node(p) for p in np.asarray(pts)]
        self.layers["line"].append({"token": t, "node_tokens": nodes})
        return t, nodes

    def record(self, layer: str, **fields) -> str:
        t = self.token(layer)
        self.layers[layer].append({"token": t, **fields})
        return t


def arcline_path(lane) -> dict:
    """The arcline_path_3 record of one highway-env lane (global frame, yaw in radians)."""
    L = float(lane.length)
    p0, p1 = lane.position(0.0, 0.0), lane.position(L, 0.0)
    h0, h1 = float(lane.heading_at(0.0)), float(lane.heading_at(L))
    wrap = lambda a: float((a + np.pi) % (2 * np.pi) - np.pi)  # noqa: E731
    rec = {"start_pose": [float(p0[0]), float(p0[1]), wrap(h0)], "end_pose": [float(p1[0]), float(p1[1]), wrap(h1)]}
    if isinstance(lane, StraightLane):
        rec.update(shape="LSR", radius=999.999, segment_length=[0.0, L, 0.0])
    elif isinstance(lane, CircularLane):
        left = lane.direction == 1  # phase increasing = counter-clockwise in the y-up frame
        rec.update(shape="LSL" if left else "RSR", radius=float(lane.radius), segment_length=[L, 0.0, 0.0])
    else:
        raise TypeError(f"cannot export lane type {type(lane).__name__}")
    return rec


def _ribbon(info: LaneInfo) -> tuple[np.ndarray, np.ndarray]:
    """Left and right lane edges (N, 2) each, in driving order."""
    n = max(2, int(np.ceil(info.length / 2.0)) + 1)
    s = np.linspace(0.0, info.length, n)
    left = np.array([info.lane.position(float(x), info.width / 2) for x in s])
    right = np.array([info.lane.position(float(x), -info.width / 2) for x in s])
    return left, right


def town_to_hd_map(town: Town) -> dict:
    """The map-expansion JSON dict of `town`."""
    b = _MapBuilder(town.name)
    da_polys = [b.polygon(p) for p in town.road_polygons]
    drivable = b.record("drivable_area", polygon_tokens=da_polys)
    for poly in da_polys:
        b.record("road_segment", polygon_token=poly, is_intersection=town.kind != "arterial",
                 drivable_area_token=drivable)
    lane_tokens: dict = {}
    arcline: dict[str, list] = {}
    for key, info in town.lanes.items():
        left, right = _ribbon(info)
        poly = b.polygon(np.concatenate([left, right[::-1]]))
        if info.role == "junction":
            tok = b.record("lane_connector", polygon_token=poly)
        else:
            from_edge, _ = b.line(np.array([left[0], right[0]]))
            to_edge, _ = b.line(np.array([left[-1], right[-1]]))
            l_type = "DOUBLE_DASHED_WHITE" if info.left is not None else "SINGLE_SOLID_YELLOW"
            r_type = "DOUBLE_DASHED_WHITE" if info.right is not None else "SINGLE_SOLID_WHITE"
            tok = b.record("lane", polygon_token=poly, lane_type="CAR", from_edge_line_token=from_edge,
                           to_edge_line_token=to_edge,
                           left_lane_divider_segments=[{"node_token": b.node(p), "segment_type": l_type} for p in left],
                           right_lane_divider_segments=[{"node_token": b.node(p), "segment_type": r_type}
                                                        for p in right])
        lane_tokens[key] = tok
        arcline[tok] = [arcline_path(info.lane)]
    connectivity = {tok: {"incoming": [], "outgoing": []} for tok in lane_tokens.values()}
    for key, tok in lane_tokens.items():
        for key2, tok2 in lane_tokens.items():
            if key2[0] == key[1] and np.linalg.norm(town.lanes[key].lane.position(town.lanes[key].length, 0)
                                                    - town.lanes[key2].lane.position(0.0, 0)) < 0.5:
                connectivity[tok]["outgoing"].append(tok2)
                connectivity[tok2]["incoming"].append(tok)
    cw_tokens = [b.record("ped_crossing", polygon_token=b.polygon(c.polygon), road_segment_token="")
                 for c in town.crosswalks]
    for p in town.sidewalk_polygons:
        b.record("walkway", polygon_token=b.polygon(p))
    for sl in town.stop_lines:
        d = sl[1] - sl[0]
        d = d / max(np.linalg.norm(d), 1e-9)
        n = np.array([-d[1], d[0]]) * 0.2
        poly = b.polygon(np.array([sl[0] - n, sl[1] - n, sl[1] + n, sl[0] + n]))
        mid = sl.mean(axis=0)
        near = int(np.argmin([np.linalg.norm(c.centre - mid) for c in town.crosswalks])) if town.crosswalks else None
        if town.signal_groups is not None:
            line_tok, _ = b.line(sl)
            tl = b.record("traffic_light", line_token=line_tok, traffic_light_type="VERTICAL",
                          from_road_block_token="", items=[],
                          pose={"tx": float(mid[0]), "ty": float(mid[1]), "tz": 3.0, "rx": 0.0, "ry": 0.0, "rz": 0.0})
            b.record("stop_line", polygon_token=poly, stop_line_type="TRAFFIC_LIGHT", ped_crossing_tokens=[],
                     traffic_light_tokens=[tl], road_block_token="")
        else:
            b.record("stop_line", polygon_token=poly, stop_line_type="PED_CROSSING",
                     ped_crossing_tokens=[cw_tokens[near]] if near is not None else [], traffic_light_tokens=[],
                     road_block_token="")
    for m in town.markings:
        if m.color == "yellow":
            line_tok, _ = b.line(m.points)
            b.record("road_divider", line_token=line_tok, road_segment_token="")
        elif m.dashed:
            line_tok, nodes = b.line(m.points)
            b.record("lane_divider", line_token=line_tok,
                     lane_divider_segments=[{"node_token": t, "segment_type": "DOUBLE_DASHED_WHITE"} for t in nodes])
    xmin, ymin, xmax, ymax = town.extent
    out = {"version": MAP_VERSION, **b.layers, "connectivity": connectivity, "arcline_path_3": arcline,
           "canvas_edge": [float(xmax - xmin), float(ymax - ymin)]}
    return out
