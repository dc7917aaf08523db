"""`simscenes generate --executor ray`: every scene a Ray task.

A task runs `generate_scene` (`simscenes.generate.traced_scene`) in a Ray worker process, which writes the scene into the dataset folder
itself (so on a cluster `--out` must be storage every node sees) and returns its timings. Ray reuses
a worker process for task after task, and the renderer is cached per process
(`simscenes.generate._renderer`), so each worker builds its OpenGL context and renderer once, not
once per scene. The bytes of a scene depend only on its seed, so the dataset is the one that
`--workers 1` writes. Ray is the optional extra `pip install .[distributed]`.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import os
from collections.abc import Iterator
from pathlib import Path

from simscenes.errors import UserError

INSTALL_HINT = "Ray is not installed; install the optional extra with `pip install .[distributed]` (or `pip install ray`)"


def check_ray_installed() -> None:
    """A one-line UserError saying how to install Ray when it is missing (without importing it: slow)."""

    if importlib.util.find_spec("ray") is None:
        raise UserError(INSTALL_HINT)


def import_ray():
    """The `ray` module, or a one-line UserError saying how to install it."""
    try:
        import ray  # an optional dependency (the [distributed] extra), and slow to import
    except ImportError:
        raise UserError(INSTALL_HINT) from None
    return ray


def _init(ray, address: str | None) -> bool:
    """Connect to `address` (or start a local instance); True if this call started it."""
    if ray.is_initialized():
        return False
    # Workers must see the same packages and OpenGL platform as this process.
    env = {k: os.environ[k] for k in ("PYTHONPATH", "PYOPENGL_PLATFORM") if k in os.environ}
    try:
        ray.init(address=address, runtime_env={"env_vars": env} if env else None,
                 include_dashboard=False, log_to_driver=False)
    except (ConnectionError, ValueError, RuntimeError) as err:
        raise UserError(f"--address {address}: cannot join the Ray cluster ({str(err).splitlines()[0]})") from None
    return True


def ray_scenes(cfg, indices: list[int], scene_task) -> Iterator[tuple[int, dict]]:
    """Run ``scene_task(cfg, index) -> (index, timings)`` (a module-level function, which Ray ships by
    name: `simscenes.generate.traced_scene`) for every index as Ray tasks; yields its results as tasks
    finish."""
    ray = import_ray()
    # Workers do not share this process's working directory.
    cfg = dataclasses.replace(cfg, out_dir=Path(cfg.out_dir).resolve())
    started = _init(ray, cfg.address)
    pending = []
    try:
        # One CPU per task: a task is one renderer, which uses one core (llvmpipe).
        task = ray.remote(num_cpus=1)(scene_task)
        pending = [task.remote(cfg, i) for i in indices]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        for ref in pending:  # an error or Ctrl-C: no scene goes on being written behind our back
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
