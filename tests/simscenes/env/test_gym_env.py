"""simscenes' gymnasium environments: gymnasium's checker, determinism, crash and progress rewards,
meta-actions, configuration, and a cheap `import simscenes`."""
from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import shapely
from gymnasium.utils.env_checker import check_env

import simscenes  # noqa: F401  (registers the environments)
from simscenes.env import ENV_IDS
from simscenes.env.observation import AGENT_FEATURES, EGO_FEATURES
from simscenes.errors import UserError
from simscenes.scene import REAR_AXLE_BEHIND_CENTRE_M

TINY = {"observation": {"camera_scale": 0.05, "depth": True}, "duration_s": 3.0}  # 80x45 cameras


def _make(env_id="simscenes/Intersection-v0", **config):
    cfg = {**TINY, **config}
    cfg["observation"] = {**TINY["observation"], **config.get("observation", {})}
    return gym.make(env_id, render_mode="rgb_array", config=cfg)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env_passes_on_every_registered_env(env_id):
    env = _make(env_id)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=3)
    assert obs["images"].shape == (6, 45, 80, 3) and obs["depth"].shape == (6, 45, 80)
    assert env.render().shape == (90, 240, 3)  # the 2 x 3 mosaic
    env.close()


def test_check_env_passes_with_meta_actions_and_ground_truth_only():
    env = _make("simscenes/Arterial-v0", action={"type": "DiscreteMetaAction"},
                observation={"cameras": False, "depth": False})
    check_env(env.unwrapped)
    assert env.action_space == gym.spaces.Discrete(5)
    assert "images" not in env.observation_space.spaces
    env.reset(seed=0)
    assert env.render().shape == (400, 400, 3)  # bird's-eye when there are no cameras


def _rollout(seed, actions):
    env = _make()
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, *_ = env.step(a)
        out.append(obs)
    return out


def test_same_seed_and_actions_give_identical_observations():
    actions = [np.array([0.5, 0.0], np.float32), np.array([-0.3, 0.1], np.float32), np.array([0.0, -0.1], np.float32)]
    a, b = _rollout(7, actions), _rollout(7, actions)
    for oa, ob in zip(a, b):
        assert oa.keys() == ob.keys()
        for k in oa:
            assert np.array_equal(oa[k], ob[k]), k
    c = _rollout(8, actions)
    assert not np.array_equal(a[0]["ego"], c[0]["ego"])  # another seed, another scene


def test_a_crash_ends_the_episode_with_the_collision_reward():
    env = _make(observation={"cameras": False, "depth": False}, reward={"collision": -7.5})
    env.reset(seed=5)
    u = env.unwrapped
    ego = u.ego
    cone = u.statics[0]  # put a barrier-sized obstacle 8 m ahead of the ego, in its path
    cone.center = ego.xy + 8.0 * np.array([np.cos(ego.heading), np.sin(ego.heading)])
    cone.size_wlh = np.array([3.0, 1.0, 1.0])
    cone.yaw = ego.heading
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and not truncated
    assert info["crashed"] and reward == -7.5


def test_leaving_the_road_ends_the_episode_with_the_offroad_reward():
    env = _make("simscenes/Arterial-v0", observation={"cameras": False, "depth": False}, reward={"offroad": -2.5})
    env.reset(seed=0)
    road = env.unwrapped.road
    for _ in range(10):  # hard right: off the kerb within a few steps
        _, reward, terminated, _, info = env.step(np.array([0.5, -1.0], np.float32))
        if terminated:
            break
    assert terminated and info["offroad"] and not info["crashed"] and reward == -2.5
    assert not shapely.contains_xy(road, *env.unwrapped.ego.xy)
    env = _make("simscenes/Arterial-v0", observation={"cameras": False, "depth": False}, offroad_terminal=False)
    env.reset(seed=0)
    rewards = [env.step(np.array([0.5, -1.0], np.float32))[1] for _ in range(4)]
    assert rewards[-1] == -5.0  # still off the road, still penalised, not ended


def test_progress_reward_is_metres_along_the_route_and_time_out_truncates():
    env = _make(observation={"cameras": False, "depth": False}, duration_s=1.5, reward={"progress_per_m": 0.25})
    _, info = env.reset(seed=2)
    s0, total = info["route_s"], 0.0
    for k in range(3):
        _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0], np.float32))
        assert reward == pytest.approx(0.25 * info["progress_m"], abs=1e-12)
        assert not terminated and truncated == (k == 2)  # 3 steps of 0.5 s = the 1.5 s time-out
        total += info["progress_m"]
    assert info["time_s"] == pytest.approx(1.5)
    assert info["route_s"] - s0 == pytest.approx(total)
    assert total > 5.0  # it drives on at its initial speed (6-8 m/s) with no acceleration


def test_observation_is_in_the_ego_frame():
    env = _make(observation={"cameras": False, "depth": False})
    obs, _ = env.reset(seed=4)
    u = env.unwrapped
    ego = obs["ego"]
    assert len(ego) == len(EGO_FEATURES) and obs["agents"].shape[1] == len(AGENT_FEATURES)
    valid = obs["agents_valid"].astype(bool)
    assert valid.sum() >= 3
    c, s = np.cos(ego[2]), np.sin(ego[2])
    origin = ego[:2] - REAR_AXLE_BEHIND_CENTRE_M * np.array([c, s])
    by_id = {a.instance_id: a for a in u.current}
    for row in obs["agents"][valid]:  # each row's global position, back through the ego pose
        a = by_id[int(row[AGENT_FEATURES.index("instance_id")])]
        assert np.allclose(origin + row[0] * np.array([c, s]) + row[1] * np.array([-s, c]), a.translation[:2],
                           atol=1e-3)
    d = np.hypot(obs["agents"][valid, 0], obs["agents"][valid, 1])
    assert np.all(np.diff(d) >= -1e-4)  # nearest first


def test_meta_actions_change_the_target_speed_and_the_lane():
    env = _make("simscenes/Arterial-v0", action={"type": "DiscreteMetaAction", "target_speeds": [2.0, 10.0]},
                observation={"cameras": False, "depth": False}, duration_s=10.0)
    env.reset(seed=1)
    u = env.unwrapped
    for _ in range(6):
        env.step(4)  # SLOWER: towards 2 m/s
    assert u.ego.v == pytest.approx(2.0, abs=0.6)
    for _ in range(6):
        env.step(3)  # FASTER: towards 10 m/s
    assert u.ego.v == pytest.approx(10.0, abs=1.5)
    info = u.town.lanes[u.ego.route.lanes[0]]
    side, target = ("LANE_LEFT", info.left) if info.left is not None else ("LANE_RIGHT", info.right)
    env.step({"LANE_LEFT": 0, "LANE_RIGHT": 2}[side])
    assert u.ego.route.lanes[0] == target
    for _ in range(8):
        env.step(1)  # IDLE: settles on the new lane's centre line
    assert abs(u.ego.lat) < 0.3


def test_configure_takes_effect_at_reset_and_unknown_keys_are_errors():
    env = _make()
    env.reset(seed=0)
    env.unwrapped.configure({"observation": {"camera_scale": 0.1}})
    obs, _ = env.reset(seed=0)
    assert obs["images"].shape == (6, 90, 160, 3)
    assert env.unwrapped.config["observation"]["depth"] is True  # sections merge key by key
    with pytest.raises(UserError, match="colour"):
        env.unwrapped.configure({"colour": 1})
    with pytest.raises(UserError, match="observation.'cams'"):
        env.unwrapped.configure({"observation": {"cams": False}})
    with pytest.raises(UserError, match="policy_frequency"):
        env.unwrapped.configure({"policy_frequency": 3})
    assert env.unwrapped.default_config()["action"]["type"] == "ContinuousAction"


def test_import_simscenes_registers_without_loading_the_world():
    code = ("import sys, simscenes, gymnasium; "
            "assert 'simscenes/Roundabout-v0' in gymnasium.registry; "
            "heavy = [m for m in ('simscenes.env.environment', 'renderers.renderer', 'OpenGL', 'torch', 'highway_env') "
            "if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
