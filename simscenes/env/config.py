"""The environment's configuration, the highway-env way: a plain dict from `default_config()`,
changed with `gym.make(id, config={...})` or `env.unwrapped.configure({...})` (takes effect at the
next `reset`). Nested sections ("observation", "action", "reward") are merged key by key; an
unknown key is an error that names it.
"""
from __future__ import annotations

import copy

from simscenes.config import PRESETS, TOWN_KINDS
from simscenes.errors import UserError

ACTION_TYPES = ("ContinuousAction", "DiscreteMetaAction")
RENDER_VIEWS = ("auto", "mosaic", "birdseye")


def default_config() -> dict:
    """The documented defaults (docs/CONTRACTS.md, "simscenes gymnasium environments")."""
    return {
        "town": "intersection",  # town kind; set by the registered id
        "preset": "mini",  # world preset: how many agents (simscenes.config.PRESETS)
        "dataset_seed": 0,  # the town is town `town_index` of that kind in datasets made with this seed
        "town_index": 0,
        "duration_s": 20.0,  # time-out [s]: the episode is truncated after this much simulated time
        "policy_frequency": 2,  # env steps per simulated second [Hz]; must divide the 10 Hz simulation
        "hide_cues": False,  # render with lamps dark and heads fixed (behaviour unchanged)
        "cue_scale": 1.0,  # size of the cue lamps and heads (1 = realistic)
        "observation": {
            "cameras": True,  # six RGB images (H, W, 3) uint8 in renderers.rig.CAMERA_NAMES order
            "camera_scale": 0.25,  # image size as a share of 1600x900 (0.25: 400x225)
            "depth": False,  # six depth maps (H, W) float32 [m], 0 where nothing was hit
            "agents": True,  # ground-truth agent states with their cue states (ego frame)
            "ego": True,  # the ego's state
            "lanes": True,  # HD-map lane centre lines near the ego (ego frame)
            "max_agents": 64,  # rows of the agents array (nearest first; the rest dropped)
            "max_lanes": 32,  # rows of the lanes array (nearest first)
            "lane_points": 20,  # points per lane polyline (resampled evenly along it)
            "range_m": 60.0,  # agents and lanes within this distance of the ego [m]
        },
        "action": {
            "type": "ContinuousAction",  # or "DiscreteMetaAction" (highway-env's five meta-actions)
            "acceleration_range": [-5.0, 5.0],  # [m/s^2] what action 0's -1..1 maps to (highway-env's)
            "steering_range": [-0.7853981633974483, 0.7853981633974483],  # [rad] (highway-env's +-pi/4)
            "target_speeds": [0.0, 4.0, 8.0, 12.0],  # [m/s] the speeds FASTER / SLOWER step through
        },
        "reward": {
            "progress_per_m": 0.05,  # per metre driven along the ego's route
            "arrival": 1.0,  # added when the ego reaches the end of its route (terminates)
            "collision": -5.0,  # the whole reward of the step in which the ego's box touches another
            "offroad": -5.0,  # the whole reward of the step in which the ego's centre leaves the road
        },
        "offroad_terminal": True,  # leaving the road ends the episode
        "render_view": "auto",  # render(): "mosaic" (six cameras), "birdseye", "auto" (mosaic if cameras)
        "birdseye_px": 400,  # side of the bird's-eye frame [px]
        "birdseye_range_m": 40.0,  # it shows +-this around the ego [m]
    }


def merge_config(base: dict, update: dict | None) -> dict:
    """`base` with `update` applied (sections merged key by key); unknown keys raise UserError."""
    out = copy.deepcopy(base)
    for key, value in (update or {}).items():
        if key not in out:
            raise UserError(f"unknown config key {key!r}; known: {', '.join(sorted(out))}")
        if isinstance(out[key], dict):
            if not isinstance(value, dict):
                raise UserError(f"config {key!r} must be a dict of {', '.join(sorted(out[key]))}")
            for sub, v in value.items():
                if sub not in out[key]:
                    raise UserError(f"unknown config key {key}.{sub!r}; known: {', '.join(sorted(out[key]))}")
                out[key][sub] = copy.deepcopy(v)
        else:
            out[key] = copy.deepcopy(value)
    check_config(out)
    return out


def check_config(cfg: dict) -> None:
    """Cross-field checks; a bad value raises UserError naming the key."""
    if cfg["town"] not in TOWN_KINDS:
        raise UserError(f"config 'town' must be one of {', '.join(TOWN_KINDS)}, got {cfg['town']!r}")
    if cfg["preset"] not in PRESETS:
        raise UserError(f"config 'preset' must be one of {', '.join(sorted(PRESETS))}, got {cfg['preset']!r}")
    for key in ("dataset_seed", "town_index"):
        if not isinstance(cfg[key], int) or cfg[key] < 0:
            raise UserError(f"config {key!r} must be a whole number >= 0, got {cfg[key]!r}")
    f = cfg["policy_frequency"]
    if not isinstance(f, int) or f < 1 or 10 % f:
        raise UserError(f"config 'policy_frequency' must divide the 10 Hz simulation (1, 2, 5, 10), got {f!r}")
    if not cfg["duration_s"] > 0:
        raise UserError(f"config 'duration_s' must be > 0, got {cfg['duration_s']!r}")
    if cfg["action"]["type"] not in ACTION_TYPES:
        raise UserError(f"config action.type must be one of {', '.join(ACTION_TYPES)}, got {cfg['action']['type']!r}")
    if len(cfg["action"]["target_speeds"]) < 1:
        raise UserError("config action.target_speeds must hold at least one speed")
    obs = cfg["observation"]
    if not 0.0 < obs["camera_scale"] <= 4.0:
        raise UserError(f"config observation.camera_scale must be in (0, 4], got {obs['camera_scale']!r}")
    for key in ("max_agents", "max_lanes", "lane_points"):
        if not isinstance(obs[key], int) or obs[key] < (2 if key == "lane_points" else 1):
            raise UserError(f"config observation.{key} must be a whole number >= 1 (lane_points >= 2), "
                            f"got {obs[key]!r}")
    if cfg["render_view"] not in RENDER_VIEWS:
        raise UserError(f"config 'render_view' must be one of {', '.join(RENDER_VIEWS)}, got {cfg['render_view']!r}")
    if not any(obs[k] for k in ("cameras", "depth", "agents", "ego", "lanes")):
        raise UserError("config observation: at least one of cameras, depth, agents, ego, lanes must be on")
