"""simscenes as a gymnasium environment: the same towns, agents, cues and renderer, driven in closed loop.

    import gymnasium as gym
    import simscenes  # registers simscenes/<Town>-v0

    env = gym.make("simscenes/Intersection-v0", render_mode="rgb_array",
                   config={"action": {"type": "DiscreteMetaAction"}})
    obs, info = env.reset(seed=0)

Registration happens on `import simscenes` and costs only gymnasium's import: entry points are
strings, the world and the renderer load on the first `gym.make`.
"""
from __future__ import annotations

from gymnasium.envs.registration import register, registry

# registered id -> town kind (simscenes.config.TOWN_KINDS)
ENV_IDS = {
    "simscenes/Intersection-v0": "intersection",
    "simscenes/TJunction-v0": "tjunction",
    "simscenes/Roundabout-v0": "roundabout",
    "simscenes/Arterial-v0": "arterial",
}


def register_envs() -> None:
    """Register every town's environment with gymnasium (idempotent)."""

    for env_id, town in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="simscenes.env.environment:SimScenesEnv", kwargs={"town": town})
