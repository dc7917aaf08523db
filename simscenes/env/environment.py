"""SimScenesEnv: one town of `simscenes generate`, driven one policy step at a time.

The world (towns, agents, IDM/MOBIL behaviour, junction reservations, pedestrians, spawning) is
`simscenes.agents.world.World`, built by `simscenes.scene.build_world` exactly as for a dataset
scene; only the ego is handed to the policy (simscenes.env.ego). Cues come from
simscenes.env.online, images from the dataset renderer (renderers.SixCameraRenderer).

Step: the action is held for 10 / policy_frequency simulation steps of 0.1 s. After each of them the
ego's box is tested against every other box (vehicles, pedestrians, parked cars, clutter) and its
centre against the road surface. Reward of a step (config "reward"):

    collision      -> reward = collision, terminated            (the whole reward of that step)
    off the road   -> reward = offroad, terminated if offroad_terminal
    otherwise      -> reward = progress_per_m * (metres advanced along the ego's route)
                      + arrival, terminated, once the ego reaches its route's end
    time-out       -> truncated once duration_s of simulated time has passed
"""
from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")  # before anything imports OpenGL

import gymnasium as gym
import numpy as np
import shapely
from gymnasium import spaces
from highway_env import utils

from renderers.rig import nuscenes_rig
from simscenes.agents.geometry import overlaps_any
from simscenes.config import PRESETS
from simscenes.env.config import default_config, merge_config
from simscenes.env.ego import META_ACTIONS, DrivenEgo, MetaController, bicycle_step, project_on_route
from simscenes.env.episode import write_episode
from simscenes.env.observation import LaneIndex, agents_array, observation_space
from simscenes.env.online import OnlineCues
from simscenes.env.pictures import birdseye, mosaic
from simscenes.generate import _renderer
from simscenes.scene import Keyframe, SceneRecord, build_world, dataset_town, ego_pose, scene_start_us

ZFAR_M = 200.0  # the renderer's far plane [m]: the largest depth
ARRIVAL_MARGIN_M = 5.0  # the ego has arrived when its centre is this close to its route's end [m]


class SimScenesEnv(gym.Env):
    """A simscenes town as a gymnasium environment (see the module docstring and docs/CONTRACTS.md)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, town: str = "intersection", config: dict | None = None, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.config = merge_config(default_config(), {"town": town})
        self.configure(config)
        self._define_spaces()
        self.world = None
        self._frames = None
        self._visuals: dict = {}
        self._episode = 0
        self._scene_key, self._scene = None, None  # the renderer's scene built for this env, and for what

    # ---- configuration (highway-env's habits) ----
    @classmethod
    def default_config(cls) -> dict:
        """The default configuration (simscenes.env.config.default_config)."""
        return default_config()

    def configure(self, config: dict | None) -> None:
        """Merge `config` into the configuration; it takes effect at the next reset()."""
        self.config = merge_config(self.config, config)

    def _define_spaces(self) -> None:
        """Spaces, town, lane index and road surface from the configuration (at construction and reset)."""
        cfg = self.config
        self.world_cfg = PRESETS[cfg["preset"]]
        self.rig = nuscenes_rig(cfg["observation"]["camera_scale"])
        cam = self.rig[self.rig.names[0]]
        self.observation_space = observation_space(cfg["observation"], cam.width, cam.height, ZFAR_M)
        act = cfg["action"]
        if act["type"] == "DiscreteMetaAction":
            self.action_space = spaces.Discrete(len(META_ACTIONS))
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.metadata = {**self.metadata, "render_fps": cfg["policy_frequency"]}

        wcfg = self.world_cfg
        self.town = dataset_town(wcfg, cfg["dataset_seed"], wcfg.town_kinds.index(cfg["town"]), cfg["town_index"])
        self.lanes = _lane_index(self.town, cfg["observation"]["lane_points"])
        self.road = _road_surface(self.town)
        self.static_world = _static_world(self.town)
        self._applied = repr(cfg)

    # ---- gymnasium API ----
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: a new scene of the town, drawn from `seed` (same seed -> same episode)."""
        super().reset(seed=seed)
        if repr(self.config) != self._applied:
            self._define_spaces()

        self.scene_seed = int(self.np_random.integers(2 ** 31 - 1))
        for attempt in range(self.world_cfg.max_attempts):
            world, statics = build_world(self.world_cfg, self.town, self.scene_seed, attempt)
            ego = DrivenEgo.take_over(world.ego)
            world.vehicles[0] = world.ego = ego
            if not _hits(ego, world, statics):
                break
        self.world, self.statics, self.ego = world, statics, ego
        world.ego_driver = self._drive
        self.controller = MetaController(np.asarray(self.config["action"]["target_speeds"], dtype=float))
        self.controller.reset(ego.v)
        self._control = (0.0, 0.0)
        self.t_s, self.steps = 0.0, 0
        world.record(0.0)
        self.cues = OnlineCues(self.scene_seed)
        self.keyframes: list[Keyframe] = []
        self._episode += 1
        self._visuals = {}
        self._snapshot()
        self.outcome = {"crashed": False, "offroad": False, "arrived": False}
        return self._observe(), self._info(0.0)

    def step(self, action):
        """Hold `action` for one policy period; returns (obs, reward, terminated, truncated, info)."""
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        cfg, ego = self.config, self.ego
        if cfg["action"]["type"] == "DiscreteMetaAction":
            self.controller.act(ego, self.town, int(action))
        else:
            a = np.clip(np.asarray(action, dtype=float).reshape(2), -1.0, 1.0)
            self._control = (utils.lmap(a[0], [-1, 1], cfg["action"]["acceleration_range"]),
                             utils.lmap(a[1], [-1, 1], cfg["action"]["steering_range"]))
        dt = self.world_cfg.sim_dt_s
        s_before = ego.s
        crashed = offroad = False
        for _ in range(10 // cfg["policy_frequency"]):
            self.world.step(self.t_s, dt)
            self.steps += 1
            self.t_s = self.steps * dt
            self.world.record(self.t_s)
            crashed = _hits(ego, self.world, self.statics)
            arrived = ego.s >= ego.route.length - ARRIVAL_MARGIN_M
            # the road ends where the route does: past its end the ego has arrived, not left the road
            offroad = not arrived and not shapely.contains_xy(self.road, *ego.xy)
            if self._on_keyframe():  # every 2 Hz keyframe goes into the episode, whatever the policy rate
                self._snapshot()
            if crashed or arrived or (offroad and cfg["offroad_terminal"]):
                break
        if self._snapshot_t != self.t_s:
            self._snapshot()
        r = cfg["reward"]
        progress = ego.s - s_before
        if crashed:
            reward = float(r["collision"])
        elif offroad:
            reward = float(r["offroad"])
        else:
            reward = float(r["progress_per_m"] * progress + (r["arrival"] if arrived else 0.0))
        terminated = bool(crashed or arrived or (offroad and cfg["offroad_terminal"]))
        truncated = bool(not terminated and self.t_s >= cfg["duration_s"] - 1e-9)
        self.outcome = {"crashed": bool(crashed), "offroad": bool(offroad), "arrived": bool(arrived and not crashed)}
        return self._observe(), reward, terminated, truncated, self._info(progress)

    def render(self):
        """An (H, W, 3) uint8 frame: the six-camera mosaic or a bird's-eye view (config "render_view")."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None

        view = self.config["render_view"]
        if view == "auto":
            view = "mosaic" if self.config["observation"]["cameras"] else "birdseye"
        if view == "mosaic":
            frames = self._frames if self._frames is not None else self._render_cameras()
            return mosaic([f.rgb for f in frames], self.rig.names)
        return birdseye(self.town, self.static_world, self.current, self.ego, self.config["birdseye_px"],
                        self.config["birdseye_range_m"])

    def close(self) -> None:
        """Nothing to free: the renderer is shared by every environment of the process."""
        self.world = None

    # ---- the episode as a nuScenes scene ----
    def scene_record(self, name: str = "scene-0000"):
        """The episode so far as a SceneRecord (its 2 Hz keyframes), for the dataset writer."""

        base = scene_start_us(self.scene_seed)
        intents = self.cues.intents(self.world, self.statics,
                                    lambda t: None if t is None else int(base + round(t * 1e6)))
        return SceneRecord(name, self.town.name, self.scene_seed, self.static_world, list(self.keyframes), intents)

    def write_scene(self, out_dir, name: str = "scene-0000") -> dict:
        """Write the episode so far as a one-scene nuScenes-format dataset under `out_dir` (new or empty)."""

        return write_episode(self, out_dir, name)

    # ---- internals ----
    def _drive(self, ego: DrivenEgo, t_s: float, dt: float) -> None:
        """World.ego_driver: one simulation step of the ego under the current action."""
        if self.config["action"]["type"] == "DiscreteMetaAction":
            accel, steering = self.controller.control(ego)
        else:
            accel, steering = self._control
        v_before = ego.v
        bicycle_step(ego, accel, steering, dt)
        ego.s, ego.lat = project_on_route(ego.route, ego.xy, ego.s)
        row = ego.hist[-1]
        ego.hist[-1] = row[:5] + ((ego.v - v_before) / dt,) + row[6:]

    def _on_keyframe(self) -> bool:
        k = self.t_s / self.world_cfg.keyframe_interval_s
        return abs(k - round(k)) < 1e-6

    def _snapshot(self) -> None:
        """The agents now (with cue states); a keyframe of the episode record on the 2 Hz grid."""
        self.current = self.cues.snapshot(self.world, self.statics, self.t_s)
        self._snapshot_t = self.t_s
        for a in self.current:
            self._visuals.setdefault(a.instance_id, a.visual)
        self.T_global_ego = ego_pose(self.ego.xy, self.ego.heading)
        self._frames = None
        if self._on_keyframe():
            base = scene_start_us(self.scene_seed)
            vel = self.ego.v * np.array([np.cos(self.ego.heading), np.sin(self.ego.heading)])
            self.keyframes.append(Keyframe(int(base + round(self.t_s * 1e6)), self.T_global_ego.copy(), vel,
                                           list(self.current)))

    def _render_cameras(self):

        renderer = _renderer(self.config["observation"]["camera_scale"], self.config["cue_scale"])
        key = (self._episode, len(self._visuals))
        # a new episode, new agents, or the renderer drew another scene since (another env, the writer)
        if self._scene_key != key or renderer._scene is not self._scene:
            renderer.set_scene(self.static_world, [self._visuals[k] for k in sorted(self._visuals)])
            self._scene_key, self._scene = key, renderer._scene
        self._frames = renderer.render(self.T_global_ego, [a.visual for a in self.current],
                                       hide_cues=self.config["hide_cues"], instance=False,
                                       depth=self.config["observation"]["depth"])
        return self._frames

    def _observe(self) -> dict:
        o = self.config["observation"]
        obs = {}
        if o["cameras"] or o["depth"]:
            frames = self._render_cameras()
            if o["cameras"]:
                obs["images"] = np.stack([f.rgb for f in frames])
            if o["depth"]:
                obs["depth"] = np.clip(np.stack([f.depth for f in frames]), 0.0, ZFAR_M).astype(np.float32)
        if o["agents"]:
            obs["agents"], obs["agents_valid"] = agents_array(self.current, self.T_global_ego, o["max_agents"],
                                                              o["range_m"])
        if o["ego"]:
            e = self.ego
            obs["ego"] = np.array([e.xy[0], e.xy[1], e.heading, e.v, e.accel, e.steering, e.s, e.route.length,
                                   e.lat, self.t_s], np.float32)  # EGO_FEATURES
        if o["lanes"]:
            obs["lanes"], obs["lanes_valid"] = self.lanes.near(self.T_global_ego, o["max_lanes"], o["range_m"])
        return obs

    def _info(self, progress_m: float) -> dict:
        return {"time_s": self.t_s, "scene_seed": self.scene_seed, "town": self.town.name,
                "route_s": float(self.ego.s), "progress_m": float(progress_m), **self.outcome}


def _hits(ego: DrivenEgo, world, statics) -> bool:
    """The ego's box overlaps another agent's box now (vehicles, pedestrians, parked cars, clutter)."""
    centres, sizes, yaws = [], [], []
    for v in world.vehicles:
        if not v.is_ego:
            p, h = v.pose()
            centres.append(p), sizes.append((v.width, v.length)), yaws.append(h)
    for p in world.peds:
        centres.append(p.pos), sizes.append(tuple(p.size_wlh[:2])), yaws.append(p.yaw)
    for a in statics:
        centres.append(a.center), sizes.append(tuple(a.size_wlh[:2])), yaws.append(a.yaw)
    return overlaps_any(ego.xy, np.array([ego.width, ego.length]), ego.heading,
                        np.asarray(centres, dtype=float).reshape(-1, 2), np.asarray(sizes, dtype=float).reshape(-1, 2),
                        np.asarray(yaws, dtype=float))


_TOWN_CACHE: dict = {}


def _cached(kind: str, town, build):
    key = (kind, town.name, town.seed)
    if key not in _TOWN_CACHE:
        _TOWN_CACHE[key] = build()
    return _TOWN_CACHE[key]


def _lane_index(town, lane_points: int) -> LaneIndex:
    return _cached(f"lanes{lane_points}", town, lambda: LaneIndex(town, lane_points))


def _road_surface(town):
    """The town's road surface (its road polygons less sidewalks and islands), prepared for point queries."""
    def build():
        road = shapely.union_all([shapely.Polygon(p) for p in town.road_polygons])
        geom = road.difference(shapely.union_all([shapely.Polygon(p) for p in town.sidewalk_polygons]))
        shapely.prepare(geom)
        return geom
    return _cached("road", town, build)


def _static_world(town):
    """One StaticWorld per town: the renderer keeps its uploaded mesh while the object is the same."""
    return _cached("static", town, town.static_world)
