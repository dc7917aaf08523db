"""The observation: a gymnasium Dict of fixed-shape arrays, every geometric one in the ego frame
(x forward, y left, metres, radians; origin on the ground under the rear axle, like nuScenes).

    images      (6, H, W, 3) uint8    cameras in renderers.rig.CAMERA_NAMES order    observation.cameras
    depth       (6, H, W) float32     metres along each optical axis, 0 = sky       observation.depth
    agents      (A, 17) float32       AGENT_FEATURES, nearest first, zero rows past  observation.agents
    agents_valid (A,) int8            1 where the row is an agent
    ego         (10,) float32         EGO_FEATURES (global frame, route progress)    observation.ego
    lanes       (L, P, 2) float32     lane centre lines near the ego, nearest first   observation.lanes
    lanes_valid (L,) int8
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces

from renderers.rig import CAMERA_NAMES
from renderers.types import AgentKind
from simscenes.cues import TurnSignal
from simscenes.scene import AgentState
from simscenes.town.town import Town

AGENT_FEATURES = ("x", "y", "z", "width", "length", "height", "yaw", "vx", "vy", "class", "instance_id",
                  "turn_signal", "indicator_lit", "brake", "head_yaw", "intent", "ambiguous")
EGO_FEATURES = ("x", "y", "yaw", "speed", "accel", "steering", "route_s", "route_length", "route_lateral", "time_s")
CLASSES = ("vehicle", "pedestrian", "other")  # "class" column: index here
TURN_SIGNALS = tuple(TurnSignal)  # "turn_signal" column: index here (off, left, right, hazard)
INTENTS = ("straight", "left", "right", "lane_change_left", "lane_change_right", "cross", "wait", "parked",
           "static")  # "intent" column: index here
CLASS_OF_KIND = {AgentKind.CAR: 0, AgentKind.TRUCK: 0, AgentKind.BUS: 0, AgentKind.PARKED_CAR: 0,
                  AgentKind.PEDESTRIAN: 1, AgentKind.CONE: 2, AgentKind.BARRIER: 2}


def observation_space(obs_cfg: dict, width: int, height: int, zfar_m: float) -> spaces.Dict:
    """The Dict space the configuration asks for (image size from the rig)."""
    out = {}
    n = len(CAMERA_NAMES)
    if obs_cfg["cameras"]:
        out["images"] = spaces.Box(0, 255, (n, height, width, 3), np.uint8)
    if obs_cfg["depth"]:
        out["depth"] = spaces.Box(0.0, np.float32(zfar_m), (n, height, width), np.float32)
    if obs_cfg["agents"]:
        out["agents"] = spaces.Box(-np.inf, np.inf, (obs_cfg["max_agents"], len(AGENT_FEATURES)), np.float32)
        out["agents_valid"] = spaces.MultiBinary(obs_cfg["max_agents"])
    if obs_cfg["ego"]:
        out["ego"] = spaces.Box(-np.inf, np.inf, (len(EGO_FEATURES),), np.float32)
    if obs_cfg["lanes"]:
        out["lanes"] = spaces.Box(-np.inf, np.inf, (obs_cfg["max_lanes"], obs_cfg["lane_points"], 2), np.float32)
        out["lanes_valid"] = spaces.MultiBinary(obs_cfg["max_lanes"])
    return spaces.Dict(out)


def to_ego(T_global_ego: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(..., 2) global xy -> ego xy."""
    R, t = T_global_ego[:2, :2], T_global_ego[:2, 3]
    return (np.asarray(xy, dtype=float) - t) @ R


def agents_array(agents: list[AgentState], T_global_ego: np.ndarray, max_agents: int,
                 range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, 17) AGENT_FEATURES rows of the agents within range_m, nearest first, and the (A,) valid mask."""
    out = np.zeros((max_agents, len(AGENT_FEATURES)), np.float32)
    valid = np.zeros(max_agents, np.int8)
    if not agents:
        return out, valid
    ego_yaw = float(np.arctan2(T_global_ego[1, 0], T_global_ego[0, 0]))
    xy = to_ego(T_global_ego, np.array([a.translation[:2] for a in agents]))
    d = np.hypot(xy[:, 0], xy[:, 1])
    order = [i for i in np.argsort(d, kind="stable") if d[i] <= range_m][:max_agents]
    R = T_global_ego[:2, :2]
    for row, i in enumerate(order):
        a = agents[i]
        c = a.cue
        v = np.asarray(a.velocity, dtype=float) @ R
        head = 0.0 if c.head_yaw is None else _wrap(c.head_yaw - ego_yaw)
        out[row] = (xy[i, 0], xy[i, 1], a.translation[2], *a.size_wlh, _wrap(a.yaw - ego_yaw), v[0], v[1],
                    CLASS_OF_KIND[a.kind], a.instance_id, TURN_SIGNALS.index(c.turn_signal), c.indicator_lit,
                    c.brake, head, INTENTS.index(c.intent), c.ambiguous)
        valid[row] = 1
    return out, valid


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


class LaneIndex:
    """The town's lane centre lines: dense points for distance queries, P evenly spaced points to report."""

    def __init__(self, town: Town, lane_points: int):
        self.polylines, dense, owner = [], [], []
        for i, info in enumerate(town.lanes.values()):
            s = np.linspace(0.0, info.length, lane_points)
            self.polylines.append(np.array([info.lane.position(float(x), 0.0) for x in s]))
            p, _ = info.sample()
            dense.append(p)
            owner.append(np.full(len(p), i))
        self.polylines = np.array(self.polylines)  # (n_lanes, P, 2)
        self.dense, self.owner = np.concatenate(dense), np.concatenate(owner)

    def near(self, T_global_ego: np.ndarray, max_lanes: int, range_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(L, P, 2) ego-frame polylines of the lanes passing within range_m, nearest first, and (L,) valid."""
        centre = T_global_ego[:2, 3]
        d = np.hypot(*(self.dense - centre).T)
        lane_d = np.full(len(self.polylines), np.inf)
        np.minimum.at(lane_d, self.owner, d)
        order = [i for i in np.argsort(lane_d, kind="stable") if lane_d[i] <= range_m][:max_lanes]
        out = np.zeros((max_lanes, self.polylines.shape[1], 2), np.float32)
        valid = np.zeros(max_lanes, np.int8)
        if order:
            out[:len(order)] = to_ego(T_global_ego, self.polylines[order])
            valid[:len(order)] = 1
        return out, valid
