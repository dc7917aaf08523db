"""simscenes package: the world, its nuScenes writer and, registered here, its gymnasium environments."""
from simscenes.env import register_envs as _register_envs

_register_envs()
