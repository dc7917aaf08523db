"""`vip3d experiments`: train and evaluate the paper's tables and the cue ablation, resumably.

The grid, per seed (a "cell" is one artifact or one evaluation; its directory name ends in the hash
of everything that defines it, so a finished cell is found again and never recomputed):

  models      ViP3D trained end to end (`vip3d.train`): allocentric regression (the default), egocentric
              regression, allocentric goal-based and heatmap decoders (when vip3d.config.DecoderKind has
              them), and the default on the cues-hidden dataset (--data-hidden); from perception weights
              (--init) also the default started from the weights trained without cue supervision
              (--init-no-cues) and the default with the cue-attribute loss kept on
  detector    from perception weights only: the traditional pipelines' detector, the same weights
              fine-tuned as a single-frame detector for the same steps (equal compute from the same
              start); a grid from scratch runs its pipelines on the default model's detector
  predictors  trajectory-only predictors (vip3d.baselines.predictor): on GT trajectories of the train
              split (traditional pipeline; regression / goal / heatmap decoders, allocentric / egocentric)
              and on ViP3D's own tracks of the train split (Table 2: trajectories, trajectories + queries)
  evals       `vip3d predict` + `vip3d eval` of each pipeline on val: all agents and, when the dataset
              has cue records, agents whose intent was ambiguous from motion and those of them showing a
              cue (a finished cell from before a subset existed gets it from its results file, if here)

Order, per seed and dataset: the default model, then every cell that reads its checkpoint (its
evaluation, Table 2 on its tracks), the detector and every cell that reads it (the traditional
pipelines of Tables 1, 3 and 4), then each other model with its own evaluation. Cell records travel
in git, checkpoints stay on the machine that trained them, so a checkpoint's readers must run beside it.

Tables (vip3d.experiments.tables; numbered in the order of the seed's source, vip3d.tex), each metric
averaged over vehicle and pedestrian, "mean ± std over seeds (n)":
  Table 1  traditional (Kalman filter / CenterPoint trackers) vs ViP3D
  Table 2  prediction inputs: agent trajectories / trajectories + agent queries / ViP3D (queries)
  Table 3  decoders: goal-based and heatmap, traditional (CenterPoint) vs ViP3D
  Table 4  egocentric vs allocentric, traditional (CenterPoint) vs ViP3D
  Cues     cues shown vs hidden, on all / ambiguous / cued agents (vip3d.evaluate.SUBSETS), traditional
           (CenterPoint) vs ViP3D
  Outcomes the issue's expected outcomes as EPA differences paired within a seed (expected_outcomes)
  Cue supervision  the default against its no-cue-start and cue-loss flavours (from perception weights)
  Wall time by kind of cell
Outputs: <out>/tables.md and <out>/experiments.json (every cell's metrics behind the tables), and one
directory per cell under <out>/cells/ (vip3d.experiments.cache; the kinds of cell: vip3d.experiments.cells).
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from vip3d.config import FRAME_HEADINGS, apply_set, changed_fields, get_preset, load_config
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import nonempty_split
from vip3d.data.tables import find_version_dir
from vip3d.errors import UserError
from vip3d.experiments.cache import CellCache
from vip3d.experiments.cells import GridCells
from vip3d.experiments.options import FLAVOUR_ROWS, OTHER_MODELS, PRESETS, GridOptions
from vip3d.experiments.ray_executor import RayCells
from vip3d.experiments.tables import expected_outcomes, format_tables, summarise
from vip3d.files import write_json_atomic
from vip3d.jsonable import jsonable
from vip3d.weights import file_sha256


def dataset_fingerprint(root: Path) -> dict:
    """What identifies a dataset for the cell hashes: its version folder and generator record."""
    meta = find_version_dir(Path(root), None)
    gen = meta / "simscenes_generator.json"
    sample = meta / "sample.json"
    return {"root": str(Path(root).resolve()), "version": meta.name,
            "generator": json.loads(gen.read_text()) if gen.is_file() else None,
            "sample_bytes": sample.stat().st_size if sample.is_file() else None}


class Grid:
    """Walks the grid's cells in dependency order (vip3d.experiments.cells makes them, the cache runs
    or loads them), then writes the tables."""

    def __init__(self, opts: GridOptions):
        if opts.preset not in PRESETS:
            raise UserError(f"unknown experiments preset {opts.preset!r}; choose one of {', '.join(PRESETS)}")
        if opts.frame_heading not in FRAME_HEADINGS:
            raise UserError(f"--frame-heading must be one of {', '.join(FRAME_HEADINGS)}, got {opts.frame_heading!r}")
        self.opts, preset = opts, PRESETS[opts.preset]
        self.datasets = {"cues": Path(opts.data)}
        if opts.data_hidden is not None:
            self.datasets["hidden"] = Path(opts.data_hidden)
        for tag, root in self.datasets.items():
            if not root.is_dir():
                flag = "--data" if tag == "cues" else "--data-hidden"
                raise UserError(f"{root}: dataset directory not found ({flag})")
        for root in self.datasets.values():  # before any cell: the grid trains on train, scores on val
            reader = NuScenesReader(root)
            nonempty_split(reader, "train", "train the grid's models on")
            nonempty_split(reader, "val", "evaluate the grid on")
        fingerprints = {t: dataset_fingerprint(r) for t, r in self.datasets.items()}
        # the model preset with GridOptions.config and --set over it (read once: a bad file fails here)
        base_cfg = get_preset(preset.model_preset)
        base_cfg = base_cfg if opts.config is None else load_config(opts.config, base_cfg)
        self.base_cfg = apply_set(base_cfg, list(opts.set_items))
        self.cache = CellCache(opts)
        self.make = GridCells(opts, preset, self.datasets, fingerprints, self.base_cfg, self.cache)

    def table_seeds(self) -> tuple[int, ...]:
        """The seeds of the tables: this run's, and those of the tables already in ``out`` (a dry run: this run's)."""
        seeds = set(self.opts.seeds)
        previous = self.opts.out / "experiments.json"
        if previous.is_file() and not self.opts.dry_run:
            try:
                seeds |= {int(s) for s in json.loads(previous.read_text())["seeds"]}
            except (ValueError, KeyError, TypeError) as err:  # tables are derived: say so and write them anew
                self.cache.log(f"[experiments] {previous}: not an experiments report ({type(err).__name__}: {err}); "
                               f"its tables are written anew over --seeds {' '.join(map(str, self.opts.seeds))}")
        return tuple(sorted(seeds))

    def run(self) -> dict:
        """Every cell of every seed, then the tables. With a Ray executor the grid is walked again each
        time a task ends: finished cells load, cells whose inputs are now there are submitted."""
        seeds, rows = self.walk()
        cache = self.cache
        while cache.executor is not None and cache.executor.running:
            cache.executor.finish_one(cache)
            cache.cells = {}
            seeds, rows = self.walk()
        if self.opts.dry_run:
            return {"cells": cache.cells}
        return self.tables(seeds, rows)

    def walk(self) -> tuple[tuple[int, ...], dict[str, dict[int, dict]]]:
        """Meet every cell in dependency order (running, loading or submitting it); the seeds and rows."""
        rows: dict[str, dict[int, dict]] = {}  # row -> seed -> eval cell

        def add(row: str, result: dict) -> None:  # under the loop's current seed
            rows.setdefault(row, {})[seed] = result

        seeds, make = self.table_seeds(), self.make
        for seed in seeds:
            self.cache.gathering = seed not in self.opts.seeds
            for data in self.datasets:
                # every cell that reads a checkpoint runs right after it: a checkpoint stays on the
                # machine that trained it (git keeps the cells' records only), so a grid continued
                # elsewhere could not compute them; each other model needs only its own evaluation
                suffix = "" if data == "cues" else "@hidden"
                base = make.train_model("allocentric-regression", data, seed)
                add("vip3d" + suffix, make.evaluate("vip3d", base, None, data, seed, "vip3d"))
                if data == "cues":
                    for kind, method in (("tracks", "trajectories"), ("tracks+queries", "trajectories+queries")):
                        pred = make.train_predictor(kind, data, seed, model=base)
                        add(method, make.evaluate(method, base, pred, data, seed, method))
                self.traditional_rows(data, seed, make.train_detector(data, seed, base), add)
                if data != "cues":
                    continue
                for variant, row in OTHER_MODELS:
                    model = make.train_model(variant, data, seed)
                    add(f"vip3d-{row}", make.evaluate("vip3d", model, None, data, seed, f"vip3d-{row}"))
                for flavour, row in FLAVOUR_ROWS if self.opts.init is not None else ():  # fine-tuning rows
                    model = make.train_model("allocentric-regression", data, seed, flavour)
                    add(row, make.evaluate("vip3d", model, None, data, seed, row))
        self.cache.gathering = False
        return seeds, rows

    def traditional_rows(self, data: str, seed: int, detector: dict, add) -> None:
        """The traditional pipelines on ``detector`` (Tables 1, 3 and 4; on the cues-hidden data Table 1's)."""
        make, suffix = self.make, "" if data == "cues" else "@hidden"
        gt_alloc = make.train_predictor("gt-allocentric-regression", data, seed)
        for method in ("traditional-kf", "traditional-centerpoint"):
            add(method + suffix, make.evaluate(method, detector, gt_alloc, data, seed, method))
        if data != "cues":
            return
        if self.opts.init is not None:  # the hand-picked interface with the cue: its detector's cue head
            cues = make.train_predictor("gt-allocentric-regression+cues", data, seed)
            add("traditional-kf+cues", make.evaluate("traditional-kf", detector, cues, data, seed, "traditional-kf+cues"))
        for variant, row in OTHER_MODELS:
            pred = make.train_predictor(f"gt-{variant}", data, seed)
            add(f"traditional-{row}", make.evaluate("traditional-centerpoint", detector, pred, data, seed,
                                                    f"traditional-centerpoint-{row}"))

    def tables(self, seeds: tuple[int, ...], rows: dict[str, dict[int, dict]]) -> dict:
        """Write experiments.json and tables.md from the eval cells of ``rows``; the report."""
        summary = {name: summarise(list(results.values())) for name, results in rows.items()}
        report = {"preset": self.opts.preset, "seeds": list(seeds), "run_seeds": list(self.opts.seeds),
                  "datasets": {t: str(r) for t, r in self.datasets.items()},
                  "max_steps": self.make.max_steps, "max_minutes": self.opts.max_minutes,
                  **{key: None if path is None else shown_path(path) for key, path in
                     (("init", self.opts.init), ("init_no_cues", self.opts.init_no_cues))},
                  "init_sha256": None if self.opts.init is None else file_sha256(self.opts.init),
                  "frozen_backbone": self.opts.init is not None and self.opts.feature_cache is not None,
                  "eval_future_steps": self.opts.eval_future_steps, "frame_heading": self.opts.frame_heading,
                  "config": None if self.opts.config is None and not self.opts.set_items else {
                      "path": None if self.opts.config is None else str(self.opts.config),
                      **({"set": list(self.opts.set_items)} if self.opts.set_items else {}),
                      "changed": changed_fields(self.base_cfg)},
                  "rows": summary, "outcomes": expected_outcomes(rows), "cells": self.cache.cells}
        self.opts.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.opts.out / "experiments.json", jsonable(report, nan=None))
        tables = format_tables(summary, report)
        (self.opts.out / "tables.md").write_text(tables)
        return report


def shown_path(path: Path) -> str:
    """``path`` as the tables name it: relative to the working directory where it lies under it (the
    shipped weights read ``weights/...``, not one machine's checkout), else as given."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def format_plan(cells: dict[str, dict]) -> str:
    """A dry run's cells: how many are done, then each one to run or blocked (with what blocks it)."""
    by = {s: [k for k, c in cells.items() if c.get("status") == s] for s in ("done", "to-run", "failed", "not-run")}
    lines = [f"{len(by['done'])} done, {len(by['to-run'])} to run, {len(by['failed'])} blocked, "
             f"{len(by['not-run'])} not run (filtered out by --only, computed by another process, or reading a cell that is)"]
    lines += [f"  to run   {k}" + (f" ({cells[k]['reason']})" if cells[k].get("reason") else "") for k in by["to-run"]]
    lines += [f"  blocked  {k}: {cells[k].get('reason')}" for k in by["failed"]]
    return "\n".join(lines)


def run_experiments(opts: GridOptions) -> dict:
    """Run (or resume) the grid of ``opts`` and write its tables."""
    torch.set_num_threads(opts.threads)
    grid = Grid(opts)
    if opts.executor != "ray" or opts.dry_run:
        return grid.run()
    with RayCells(opts.address, opts.threads) as cells:
        grid.cache.executor = cells
        return grid.run()
