"""The cells of `vip3d experiments` on disk: each computed once, found again by the hash of its spec.

A cell is ``fn(cell_dir) -> dict`` (a training or an evaluation) named by its kind, its name and the
hash of its spec (everything that defines it): ``<out>/cells/<kind>-<name>-<hash>/``, holding

  cell.json    {"kind", "name", "spec"}, written before it runs (``users_of`` reads the specs)
  done.json    {"status": "done", "dir", "seconds", ...its outputs}: a finished cell, loaded, never rerun
  error.txt    the traceback of a cell that raised (it is recorded as failed; the grid goes on)
  running.pid  the lock of the process computing it (vip3d.experiments.cell_lock)

``CellCache.cell`` decides, in this order, whether a cell is known (finished, failed or pending in
this run, not this run's to compute), blocked (a file it reads is lost: vip3d.experiments.lost), or
computed here (in this process, or as a Ray task through ``executor``).
"""
from __future__ import annotations

import hashlib
import json
import shlex
import time
import traceback
from pathlib import Path

from vip3d.errors import UserError
from vip3d.experiments.cell_lock import claim, holder_of, release
from vip3d.experiments.lost import artifacts, reproduce, users_of
from vip3d.experiments.options import GridOptions
from vip3d.files import write_json_atomic


def cell_hash(spec: dict) -> str:
    """The 10 hex digits that end a cell's directory name: a hash of its spec."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:10]


def run_cell(fn, cell_dir: Path) -> tuple[str, object, float]:
    """``fn(cell_dir)`` as (status, value, seconds): ("done", outputs), ("user-error", message) or
    ("error", (reason, traceback)); in this process or in a Ray worker (vip3d.experiments.ray_executor)."""
    t0 = time.perf_counter()
    try:
        return "done", fn(cell_dir), time.perf_counter() - t0
    except UserError as err:
        return "user-error", str(err), time.perf_counter() - t0
    except Exception as err:  # noqa: BLE001 - the grid goes on; CellCache.finish writes the trace to the cell
        return "error", (f"{type(err).__name__}: {err}", traceback.format_exc()), time.perf_counter() - t0


class CellCache:
    """The records of every cell this run has met (``cells``, by key "<kind>/<name>"), computing
    those it has to."""

    def __init__(self, opts: GridOptions):
        self.opts = opts
        self.cells: dict[str, dict] = {}
        self.log_lines: list[str] = []
        self.gathering = False  # True while the grid loads the finished cells of a seed not in opts.seeds
        # cell dir -> (key, fn, needs) of every cell this run has met, finished or not (lost.reproduce)
        self.recipes: dict[str, tuple[str, object, tuple]] = {}
        self.reproduced: dict[str, str | None] = {}  # lost cell dir -> None (its files are back) or why not
        self.redrawn: set[str] = set()  # lost cell dirs whose retrain finished and differs (kept in reproduce/)
        # None: cells run in this process; else vip3d.experiments.ray_executor.RayCells, which runs them as Ray tasks
        self.executor = None

    def __getstate__(self):
        """What a Ray task gets with a cell's function: the cache without the executor."""
        return {**self.__dict__, "executor": None}

    def log(self, msg: str) -> None:
        """Print and remember a line."""
        print(msg, flush=True)
        self.log_lines.append(msg)

    def cell(self, kind: str, name: str, spec: dict, fn, needs: tuple[dict | None, ...] = ()) -> dict:
        """Run ``fn(cell_dir) -> dict`` once per spec; returns {"status", "dir", ...outputs}.

        ``needs``: the finished cells whose artifacts ``fn`` reads (their files must be here).
        """
        cell_dir = self.opts.out / "cells" / f"{kind}-{name}-{cell_hash(spec)}"
        key = f"{kind}/{name}"
        self.recipes[str(cell_dir)] = (key, fn, needs)
        result = (self._known(key, cell_dir, needs) or self._inputs_lost(key, cell_dir, needs)
                  or self._compute(key, cell_dir, {"kind": kind, "name": name, "spec": spec}, fn))
        self.cells[key] = result
        return result

    def _known(self, key: str, cell_dir: Path, needs: tuple) -> dict | None:
        """The record of a cell this run does not compute now: finished, failed or pending in this run,
        or not this run's (another seed's, or filtered out by --only); None for any other."""
        done = cell_dir / "done.json"
        if done.is_file():
            return json.loads(done.read_text())
        ex = self.executor
        if ex is not None and str(cell_dir) in ex.failed:  # once per run, as in order
            return ex.failed[str(cell_dir)]
        if ex is not None and (str(cell_dir) in ex.running or
                               any(n is not None and n.get("status") == "pending" for n in needs)):
            return {"status": "pending", "dir": str(cell_dir)}  # a Ray task runs it or what it reads
        if self.gathering:
            return {"status": "not-run", "dir": str(cell_dir),
                    "reason": "its seed is not in this run's --seeds (only its finished cells are gathered)"}
        if self.opts.only is not None and not any(s in key for s in self.opts.only):
            return {"status": "not-run", "dir": str(cell_dir), "reason": "filtered out by --only"}
        return None

    def _inputs_lost(self, key: str, cell_dir: Path, needs: tuple) -> dict | None:
        """The record of a cell that reads a file a finished cell wrote and that is not here (retrained
        first with --reproduce-lost); None when every file it reads is here."""
        missing = [(c, p) for c, p in artifacts(needs) if not Path(p).is_file()]
        if not missing:
            return None
        tried = None
        if self.opts.reproduce_lost:
            tried = next((why for why in (reproduce(self, c) for c, _ in missing) if why is not None), None)
            if tried is None and self.opts.dry_run:
                return {"status": "to-run", "dir": str(cell_dir),
                        "reason": "after retraining " + ", ".join(sorted({c["dir"] for c, _ in missing}))
                                  + " to put back " + ", ".join(p for _, p in missing)}
            missing = [(c, p) for c, p in missing if not Path(p).is_file()]
            if not missing:
                return None
        return self._blocked(key, cell_dir, missing[0], tried)

    def _blocked(self, key: str, cell_dir: Path, missing: tuple[dict, str], tried: str | None) -> dict:
        """A cell whose input ``missing`` (cell, file) is lost: failed, with the commands that recompute
        it, or not run while another process retrains that input."""
        lost, path = missing
        if (holder := holder_of(Path(lost["dir"]))) is not None:  # another run is retraining it
            return self.elsewhere(key, cell_dir, holder, busy=Path(lost["dir"]))
        readers = [str(d) for d in users_of(self.opts.out / "cells", lost["dir"])]
        if lost["dir"] in self.redrawn:  # its retrain is there: keep it, it becomes the cell
            todo = (f"to take the retrain as that cell's new draw and recompute every cell that used the "
                    f"old one: rm -r {shlex.join(readers)}, then run again with --reproduce-lost")
        else:
            stale = shlex.join([lost["dir"], *readers])
            todo = f"to recompute that cell and every cell that used it: rm -r {stale}"
        retrained = "" if tried is None else f" (--reproduce-lost: {tried})"
        result = {"status": "failed", "dir": str(cell_dir),
                  "reason": f"needs {path}, which a finished cell wrote but is not here{retrained}; {todo}"}
        if not self.opts.dry_run:  # the plan lists it
            self.log(f"[experiments] {key} failed: {result['reason']}")
        return result

    def _compute(self, key: str, cell_dir: Path, record: dict, fn) -> dict:
        """Claim the cell and run ``fn`` (a dry run: say it would); ``record`` goes to its cell.json."""
        if self.opts.dry_run:  # its dependencies are done or to run before it
            holder = holder_of(cell_dir)
            return {"status": "to-run", "dir": str(cell_dir)} if holder is None else \
                self.elsewhere(key, cell_dir, holder)
        if (holder := claim(cell_dir)) is not None:
            return self.elsewhere(key, cell_dir, holder)
        done = cell_dir / "done.json"
        if done.is_file():  # the other process finished it just before we claimed it
            release(cell_dir)
            return json.loads(done.read_text())
        write_json_atomic(cell_dir / "cell.json", record)
        self.log(f"[experiments] {key} ...")
        if self.executor is not None:  # the lock stays this process's until the task's record is written
            return self.executor.submit(key, cell_dir, fn)
        try:
            outcome = run_cell(fn, cell_dir)
        finally:
            release(cell_dir)
        return self.finish(key, cell_dir, outcome)

    def finish(self, key: str, cell_dir: Path, outcome: tuple) -> dict:
        """Record what ``run_cell`` returned (done.json, or the failure and its trace) and release the cell."""
        status, value, seconds = outcome
        try:
            if status == "done":
                result = {"status": "done", "dir": str(cell_dir), "seconds": seconds, **value}
                write_json_atomic(cell_dir / "done.json", result)
            elif status == "user-error":  # a cell that cannot run is recorded, the grid goes on
                result = {"status": "failed", "dir": str(cell_dir), "reason": value}
                self.log(f"[experiments] {key} failed: {value}")
            else:  # keep the grid going; the trace goes to the cell
                reason, trace = value
                (cell_dir / "error.txt").write_text(trace)
                result = {"status": "failed", "dir": str(cell_dir), "reason": reason}
                self.log(f"[experiments] {key} failed: {reason} (see {cell_dir / 'error.txt'})")
        finally:
            release(cell_dir)
        self.cells[key] = result
        return result

    def elsewhere(self, key: str, cell_dir: Path, holder: int, busy: Path | None = None) -> dict:
        """The record of a cell that another live process is computing (its ``running.pid``), or whose
        dependency ``busy`` it is retraining."""
        reason = (f"another process (pid {holder}) is computing {busy or cell_dir}: this run leaves it, "
                  "a run after that one ends finds it finished")
        self.log(f"[experiments] {key} not run: {reason}")
        return {"status": "not-run", "dir": str(cell_dir), "reason": reason}

    def skipped(self, key: str, status: str, reason: str | None) -> dict:
        """The record of a cell that cannot run because a cell it reads did not ("not-run" / "failed")."""
        result = {"status": status, "reason": reason}
        self.cells[key] = result
        return result
