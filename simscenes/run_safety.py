"""What keeps `simscenes generate` safe against kills: one writer per dataset, workers that die with
their parent, a finished mark that lists the scene's files, and no stray temp files.

- `DatasetLock`: an exclusive flock on `<out>/.simscenes/generate.lock`, held by the generating
  process for the whole run. The kernel drops it when the holder dies, so a killed run never blocks
  the rerun, while a second live `generate` into the same folder is refused.
- `init_pool_worker` / `parent_gone`: a pool worker asks the kernel (Linux `PR_SET_PDEATHSIG`) to
  SIGKILL it when its parent dies, so no orphan of a killed run moves files into the dataset while the
  rerun cleans up; where that is not available, a worker whose parent is gone refuses to commit.
- `staged_files` / `files_complete`: a scene's finished mark (its parts file) lists every file it
  moved in with its size; a resume trusts the mark only if they are all there.
- `clean_stale`: the staging folders (`<scene>.<pid>`) and `.NAME.tmpPID` files a kill left behind
  are removed before any scene is generated: those of processes that are not alive on this host.
"""
from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import shutil
import signal
import sys
from pathlib import Path

from simscenes.errors import UserError
from simscenes.writer.jsonio import process_alive, remove_stray_temp_files

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_PARENT_PID: int | None = None  # set in pool workers only: the pid of the generate process


class ParentGone(RuntimeError):
    """Raised in a pool worker that would commit a scene after its parent died."""


class DatasetLock:
    """Exclusive, non-blocking flock on `<state_dir>/<name>` for one generate run (a run that shares
    the folder with others on purpose, one shard of several, would take a lock of its own name)."""

    def __init__(self, state_dir: Path, out: Path, name: str = "generate.lock"):
        self.path = Path(state_dir) / name
        self.out = out
        self._fd: int | None = None

    def __enter__(self) -> DatasetLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EAGAIN, errno.EACCES):
                raise UserError(f"{self.out} is being written by another simscenes generate (it holds "
                                f"{self.path}); wait for it to finish or use another --out") from None
            raise
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None


def init_pool_worker(parent_pid: int) -> None:
    """Pool initializer: die with the parent (SIGKILL on its death); exit if it is already gone."""
    global _PARENT_PID
    _PARENT_PID = parent_pid
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)


def parent_gone() -> bool:
    """True in a pool worker whose generate process has died (never in the generate process itself)."""
    return _PARENT_PID is not None and os.getppid() != _PARENT_PID


def staged_files(staging: Path) -> dict[str, int]:
    """Dataset-relative path -> size [bytes] of every file under a scene's staging folder, sorted."""
    return {p.relative_to(staging).as_posix(): p.stat().st_size
            for p in sorted(staging.rglob("*")) if p.is_file()}


def files_complete(out: Path, files: dict[str, int]) -> bool:
    """Whether every listed file is in the dataset with its listed size."""
    for rel, size in files.items():
        try:
            if (out / rel).stat().st_size != size:
                return False
        except OSError:
            return False
    return True


def clean_stale(out: Path, state_dir: Path, version_dir: str) -> None:
    """Remove what a killed run left behind: the staging folders and temp files of interrupted writes
    whose process is dead (orphaned workers of a killed run died with it; a live process's are kept)."""
    staging = state_dir / "staging"
    for folder in sorted(staging.iterdir()) if staging.is_dir() else []:
        pid = folder.name.rsplit(".", 1)[-1]
        if not pid.isdigit() or int(pid) == os.getpid() or not process_alive(int(pid)):  # no pid: an older run's
            shutil.rmtree(folder, ignore_errors=True)
    for folder in (out, state_dir, state_dir / "scenes", out / version_dir, out / "maps",
                   out / "maps" / "expansion"):
        remove_stray_temp_files(folder)
