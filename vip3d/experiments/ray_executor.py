"""`vip3d experiments --executor ray`: the grid's cells as Ray tasks, each as soon as what it reads is done.

The grid (vip3d.experiments.grid.Grid) is walked in its usual dependency order; a cell whose inputs are
finished is claimed (its lock, vip3d.experiments.cell_lock, held by this process), its cell.json written, and
its function sent to Ray, where it runs (``vip3d.experiments.cache.run_cell``) on files every node sees (``--out`` and the
datasets on shared storage); a cell that reads a cell still running is left pending. Each time a
task ends, this process writes its record exactly as a sequential run does (``CellCache.finish``:
done.json, or the failure) and walks the grid again. The lock stays: Ray schedules the cells of one
run, the lock keeps two runs over one ``--out`` (two seeds side by side) from computing a cell twice.
Ray is the optional extra `pip install .[distributed]`.
"""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import torch

from vip3d.errors import UserError
from vip3d.experiments.cache import run_cell
from vip3d.experiments.cell_lock import release

INSTALL_HINT = "Ray is not installed; install the optional extra with `pip install .[distributed]` (or `pip install ray`)"


def check_ray_installed() -> None:
    """A one-line UserError saying how to install Ray when it is missing (without importing it: slow)."""
    if importlib.util.find_spec("ray") is None:
        raise UserError(INSTALL_HINT)


def _cell_task(fn, cell_dir: str, threads: int):
    """One cell in a Ray worker, with the grid's torch threads."""
    torch.set_num_threads(threads)
    return run_cell(fn, Path(cell_dir))


class RayCells:
    """Submits cells as Ray tasks and hands their outcomes back to the grid; a context manager that
    starts (or joins, at ``address``) Ray and, on the way out, cancels what still runs."""

    def __init__(self, address: str | None, threads: int):
        check_ray_installed()
        import ray  # an optional dependency (the [distributed] extra), and slow to import

        self.ray, self.threads, self.started = ray, threads, False
        self.running: dict[str, tuple[object, str]] = {}  # cell dir -> (its task's ref, its key)
        self.failed: dict[str, dict] = {}  # cell dir -> the record of a cell that failed in this run
        if not ray.is_initialized():
            env = {k: os.environ[k] for k in ("PYTHONPATH",) if k in os.environ}
            try:
                ray.init(address=address, runtime_env={"env_vars": env} if env else None,
                         include_dashboard=False, log_to_driver=False)
            except (ConnectionError, ValueError, RuntimeError) as err:
                raise UserError(f"--address {address}: cannot join the Ray cluster "
                                f"({str(err).splitlines()[0]})") from None
            self.started = True
        self.task = ray.remote(num_cpus=threads)(_cell_task)

    def __enter__(self) -> RayCells:
        return self

    def __exit__(self, *exc) -> None:
        for cell_dir, (ref, _) in self.running.items():  # an error or Ctrl-C: stop them, free their locks
            self.ray.cancel(ref, force=True)
            release(Path(cell_dir))
        self.running.clear()
        if self.started:
            self.ray.shutdown()

    def submit(self, key: str, cell_dir: Path, fn) -> dict:
        """Start ``fn(cell_dir)`` as a task; the cell's record until it ends."""
        self.running[str(cell_dir)] = (self.task.remote(fn, str(Path(cell_dir).resolve()), self.threads), key)
        return {"status": "pending", "dir": str(cell_dir)}

    def finish_one(self, cache) -> None:
        """Wait for a task to end and record its cell in ``cache`` (``CellCache.finish``)."""
        refs = {ref: cell_dir for cell_dir, (ref, _) in self.running.items()}
        (ready,), _ = self.ray.wait(list(refs), num_returns=1)
        cell_dir = refs[ready]
        _, key = self.running.pop(cell_dir)
        try:
            outcome = self.ray.get(ready)
        except Exception as err:  # noqa: BLE001 - the worker died (killed, out of memory): the cell failed
            outcome = ("error", (f"the Ray task died: {type(err).__name__}: {str(err).splitlines()[0]}", str(err)), 0.0)
        result = cache.finish(key, Path(cell_dir), outcome)
        if result["status"] == "failed":
            self.failed[cell_dir] = result
