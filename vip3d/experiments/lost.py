"""Cells whose files are lost: a finished cell's record came with a checkout (git keeps the records),
its checkpoint or predictor did not (they stay on the machine that trained them).

``reproduce`` retrains such a cell aside (``<its dir>/reproduce``) with the threads its record says
and puts its files back when the retrain repeats it (``REPEATED``); a retrain that differs is another
draw, which replaces the cell only when no finished cell read the lost one (``users_of``).
"""
from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path

import torch

from vip3d.experiments.cell_lock import claim, release
from vip3d.files import write_json_atomic
from vip3d.safe_load import safe_torch_load

# what a retrained cell must repeat to stand for a lost one: its weights where its record has their
# digest, else (records from before it) these outputs of the training
REPEATED = ("steps", "last_loss", "final_loss", "agents")
ARTIFACTS = ("checkpoint", "predictor")  # the record keys of the files a cell writes for later cells


def weights_sha256(path: Path) -> str:
    """sha256 of the weights in a checkpoint or predictor file (their names, dtypes, shapes and values),
    not of the file, which also holds timings: a training repeated bit for bit has the same digest."""
    state = safe_torch_load(path)["model"]
    digest = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous().reshape(-1)
        digest.update(f"{name} {t.dtype} {tuple(t.shape)}\n".encode())
        digest.update(t.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def artifacts(cells: tuple[dict | None, ...]) -> list[tuple[dict, str]]:
    """(cell, file) of the files finished ``cells`` wrote for later cells (checkpoint, predictor)."""
    return [(c, c[k]) for c in cells if c is not None and c.get("status") == "done" for k in ARTIFACTS if c.get(k)]


def users_of(cells_root: Path, cell_dir: str) -> list[Path]:
    """The cell directories under ``cells_root`` whose spec names ``cell_dir``, or names a cell that
    does (the cells computed from its files), sorted."""
    specs = {}
    for record in Path(cells_root).glob("*/cell.json"):
        try:
            specs[record.parent] = json.dumps(json.loads(record.read_text())["spec"])
        except (OSError, ValueError, KeyError):
            continue  # a half-written or foreign record names no dependency
    used, frontier = set(), [str(cell_dir)]
    while frontier:
        name = json.dumps(frontier.pop())[1:-1]  # as the path appears inside a JSON string
        for d, spec in specs.items():
            if d not in used and name in spec:
                used.add(d)
                frontier.append(str(d))
    return sorted(used)


def reproduce(cache, lost: dict) -> str | None:
    """Retrain the finished cell ``lost`` (a record of ``cache``, a CellCache) whose files are not here
    and, if the retrain repeats it, put its files where its record says; None when they are back (a
    dry run: when they would be tried), else why not. A cell that no finished cell read (e.g. a
    predictor whose evaluation was blocked) has nothing to stay consistent with: a retrain that
    differs becomes the cell, its record replaced. Once per cell and run."""
    where = lost["dir"]
    if where in cache.reproduced:
        return cache.reproduced[where]
    recipe = cache.recipes.get(where)
    if recipe is None:
        return "this grid does not compute that cell"
    key, fn, needs = recipe
    for c, p in artifacts(needs):  # what it reads first (Table 2's predictors read a model)
        if not Path(p).is_file() and (why := reproduce(cache, c)) is not None:
            cache.reproduced[where] = f"it reads {p}, not reproduced either: {why}"
            return cache.reproduced[where]
    if cache.opts.dry_run:
        return None
    scratch = Path(where) / "reproduce"
    if claim(Path(where)) is not None:  # the reader finds the holder and leaves it (CellCache.cell)
        return "another process is retraining it"
    threads = int(lost.get("threads") or cache.opts.threads)
    cache.log(f"[experiments] {key}: its files are not here; retraining it in {scratch} ({threads} threads) ...")
    try:
        out, seconds = _retrain(fn, scratch, threads)
    except Exception as err:  # noqa: BLE001 - the reader is blocked with the reason, the grid goes on
        cache.reproduced[where] = f"retraining it failed: {type(err).__name__}: {err}"
        return cache.reproduced[where]
    finally:
        release(Path(where))
    fields = ["weights_sha256"] if "weights_sha256" in lost else [k for k in REPEATED if k in lost]
    differ = [f"{k} {out.get(k)!r} instead of {lost[k]!r}" for k in fields if out.get(k) != lost[k]]
    if not fields or differ:
        unread = not any((d / "done.json").is_file() for d in users_of(cache.opts.out / "cells", where))
        if unread:
            _take_new_draw(cache, key, lost, out, seconds, fields, differ, scratch)
            cache.reproduced[where] = None
            return None
        cache.redrawn.add(where)
        cache.reproduced[where] = (f"retrained in {scratch} with {threads} threads, it has "
                                   f"{'; '.join(differ) or 'nothing its record can be checked against'}: "
                                   "another draw, not the files its readers used")
        cache.log(f"[experiments] {key}: {cache.reproduced[where]}")
        return cache.reproduced[where]
    _put_back(cache, key, lost, out, {"seconds": seconds, "threads": threads, "checked": fields}, scratch)
    cache.reproduced[where] = None
    return None


def _retrain(fn, scratch: Path, threads: int) -> tuple[dict, float]:
    """``fn(scratch)`` with ``threads`` torch threads (the number before it restored); its outputs and seconds."""
    t0, before = time.perf_counter(), torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return fn(scratch), time.perf_counter() - t0
    finally:
        torch.set_num_threads(before)


def _take_new_draw(cache, key: str, lost: dict, out: dict, seconds: float, fields: list[str], differ: list[str],
                   scratch: Path) -> None:
    """The retrain becomes the cell: its files move into the cell's directory, its record replaces the old."""
    where = lost["dir"]
    record = {"status": "done", "dir": where, "seconds": seconds, **out,
              "replaced": {k: lost.get(k) for k in ("seconds", *fields)}}
    for k in ARTIFACTS:
        if out.get(k):
            Path(out[k]).replace(Path(where) / Path(out[k]).name)
            record[k] = str(Path(where) / Path(out[k]).name)
    shutil.rmtree(scratch)
    write_json_atomic(Path(where) / "done.json", record)
    lost.clear()
    lost.update(record)  # the callers hold this dict: they read the new files
    cache.cells[key] = record
    cache.log(f"[experiments] {key}: retrained in {seconds:.0f} s, another draw ({'; '.join(differ) or 'no record to check'}); "
              "no finished cell read the lost one, so this one replaces it")


def _put_back(cache, key: str, lost: dict, out: dict, reproduced: dict, scratch: Path) -> None:
    """The retrain repeats the cell: its files go where the record says, the record notes the retrain."""
    for k in ARTIFACTS:
        if lost.get(k):
            Path(out[k]).replace(lost[k])
    shutil.rmtree(scratch)
    lost.update({k: out[k] for k in ("threads", "weights_sha256") if k in out and k not in lost})
    lost["reproduced"] = reproduced
    write_json_atomic(Path(lost["dir"]) / "done.json", lost)
    cache.cells[key] = lost
    cache.log(f"[experiments] {key}: retrained in {reproduced['seconds']:.0f} s, the same "
              f"{', '.join(reproduced['checked'])}; its files are back")
