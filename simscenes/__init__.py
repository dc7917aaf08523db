"""simscenes package: the world, its nuScenes writer and, registered here, its gymnasium environments."""
import importlib.util

# gymnasium is a dependency; it is absent only where `simscenes.export.devkit_compat` is read from a
# source checkout inside nuscenes-devkit's own environment (scripts/devkit_env.sh), so the environments'
# module (which imports gymnasium) is imported only when it is there.
if importlib.util.find_spec("gymnasium") is not None:
    from simscenes.env import register_envs as _register_envs

    _register_envs()
