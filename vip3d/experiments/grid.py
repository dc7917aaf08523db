"""`vip3d experiments`: train and evaluate the paper's tables and the cue ablation, resumably.

The grid, per seed (a "cell" is one artifact or one evaluation; its directory name ends in the hash
of everything that defines it, so a finished cell is found again and never recomputed):

  models      ViP3D trained end to end (`vip3d.train`): allocentric regression (the default), egocentric
              regression, allocentric goal-based and heatmap decoders (when vip3d.config.DecoderKind has
              them), and the default on the cues-hidden dataset (--data-hidden)
  predictors  trajectory-only predictors (vip3d.baselines.predictor): on GT trajectories of the train
              split (traditional pipeline; regression / goal / heatmap decoders, allocentric / egocentric)
              and on ViP3D's own tracks of the train split (Table 2: trajectories, trajectories + queries)
  evals       `vip3d predict` + `vip3d eval` of each pipeline on val: all agents and, when the dataset
              has cue records, agents whose intent was ambiguous from motion and those of them showing a
              cue (a finished cell from before a subset existed gets it from its results file, if here)

Order, per seed and dataset: the default model, then every cell that reads its checkpoint (the
traditional pipelines on its detector for Tables 1, 3 and 4, Table 2 on its tracks), then each other
model with its own evaluation. Cell records travel in git, checkpoints stay on the machine that
trained them, so a model's readers must run beside it.

Tables (vip3d.experiments.tables; numbered in the order of the seed's source, vip3d.tex), each metric
averaged over vehicle and pedestrian, "mean ± std over seeds (n)":
  Table 1  traditional (Kalman filter / CenterPoint trackers) vs ViP3D
  Table 2  prediction inputs: agent trajectories / trajectories + agent queries / ViP3D (queries)
  Table 3  decoders: goal-based and heatmap, traditional (CenterPoint) vs ViP3D
  Table 4  egocentric vs allocentric, traditional (CenterPoint) vs ViP3D
  Cues     cues shown vs hidden, on all / ambiguous / cued agents (vip3d.evaluate.SUBSETS), traditional
           (CenterPoint) vs ViP3D
  Outcomes the issue's expected outcomes as EPA differences paired within a seed (expected_outcomes)
Outputs: <out>/tables.md and <out>/experiments.json (every cell's metrics behind the tables), and one
directory per cell under <out>/cells/.
"""
from __future__ import annotations

import hashlib
import json
import shlex
import time
import traceback
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from vip3d.baselines.predictor import PredictorConfig, PredictorTrainConfig
from vip3d.experiments.cell_lock import claim, holder_of, release
from vip3d.config import FRAME_HEADINGS, DecoderKind, PredictionFrame, changed_fields, get_preset, load_config
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import nonempty_split
from vip3d.errors import UserError
from vip3d.evaluate import SUBSETS
from vip3d.experiments.tables import expected_outcomes, format_tables, summarise
from vip3d.files import write_json_atomic
from vip3d.jsonable import jsonable

# the ViP3D models beside the default (allocentric regression) and their rows' names (Tables 3 and 4)
OTHER_MODELS = (("allocentric-goal", "goal"), ("allocentric-heatmap", "heatmap"), ("egocentric-regression", "egocentric"))


@dataclass(frozen=True)
class ExperimentPreset:
    """Sizes of a grid.

    Attributes:
        name: preset name.
        model_preset: vip3d.config preset of the ViP3D models.
        max_steps: ViP3D training steps (None: the preset's).
        predictor: trajectory-predictor sizes (decoder / frame / query_dim are set per cell).
        predictor_train: its training.
        track_match_threshold_m: matching of ViP3D tracks to GT for the Table 2 predictors [m].
    """

    name: str
    model_preset: str
    max_steps: int | None
    predictor: PredictorConfig
    predictor_train: PredictorTrainConfig
    track_match_threshold_m: float = 2.0


PRESETS = {
    # for tests: a few steps of everything; the generous track matching lets an untrained model feed
    # the Table 2 predictors
    "cpu-tiny": ExperimentPreset("cpu-tiny", "cpu-tiny", 2, PredictorConfig(hidden_dim=16, num_modes=3),
                                 PredictorTrainConfig(steps=3, batch_size=16), track_match_threshold_m=60.0),
    "cpu-small": ExperimentPreset("cpu-small", "cpu-small", None, PredictorConfig(hidden_dim=64, num_modes=6),
                                  PredictorTrainConfig(steps=3000, batch_size=128, max_minutes=10.0)),
}


@dataclass(frozen=True)
class GridOptions:
    """One `vip3d experiments` invocation.

    Attributes:
        preset: an ExperimentPreset name. data: dataset root. data_hidden: the same scenes rendered
        with cues hidden (None: no cue ablation). out: results folder. seeds: training seeds whose
        cells run; the tables also gather the finished cells of the seeds of the tables already in
        ``out`` (its experiments.json), so a run of one seed adds to them instead of replacing them
        (``Grid.table_seeds``).
        max_steps: steps of each ViP3D training, also its schedule's length (None: the preset's).
        max_minutes: wall-clock limit of each ViP3D training [min] (None: train max_steps). A time
            limit makes a model depend on the host: the same cell, retrained on the same machine on
            another day, had 1985 steps instead of 2797 and val EPA 0.060 instead of 0.133; a step
            budget (``max_steps``, no ``max_minutes``) gives the same model again.
        eval_future_steps: prediction horizon evaluated (12 = 6 s). only: run only cells whose name
        contains one of these strings (None: all). progress: progress bars. threads: torch CPU
        threads of every cell (not part of a cell's identity: it changes how many steps a
        ``max_minutes`` training gets, which its done.json records).
        frame_heading: the heading of the traditional pipelines' (allocentric) predictor frames,
            ``PredictRun.frame_heading``: "box" (each box's yaw, as the first grid ran) or "motion"
            (each track's direction of motion where it moved; their predictors learned in GT frames,
            whose yaw follows the motion). ViP3D's own frame is its model preset's
            (``PredictionConfig.frame_heading``).
        config: a JSON / TOML file of ViP3DConfig fields over the model preset, as `vip3d train
            --config` (e.g. ``{"model": {"prediction": {"motion_input_frames": 2}}}``) for every ViP3D
            model of the grid; the variants still set ``prediction.frame`` and ``prediction.decoder``.
            The changed fields are in each model cell's spec, so another config trains other cells
            (give it its own ``out``: the tables are the last invocation's).
        init: perception weights every ViP3D model of the grid starts from (``TrainRun.init``; their
            sha256 is in each model cell's spec); None: from random weights (the spec without it, so
            the grids trained from scratch keep their cells).
        dry_run: list each cell as done, to run, or blocked (it needs a file that a finished cell
            wrote and that is not here), run none, write nothing.
        reproduce_lost: a cell to run that needs a file a finished cell wrote and that is not here
            (a checkout on another machine) retrains that cell aside first, with the threads its
            done.json records where it does (else ``threads``), and puts the file back if the retrain
            gives the same weights (``weights_sha256``; records from before it: the same steps and
            last loss); training under a step budget repeats bit for bit with the same threads on
            the same kind of CPU. Otherwise the cell is blocked, the reason saying what differed and
            which readers of the old draw to remove (the retrain is kept), unless no finished cell read
            the lost file: then the retrain replaces that cell.
        executor: "local" (every cell in this process, in order) or "ray" (cells as Ray tasks as soon
            as what they read is done, vip3d.experiments.ray_executor; the same records).
        address: the Ray cluster to join (None: a local Ray instance on this machine).
    """

    preset: str
    data: Path
    out: Path
    data_hidden: Path | None = None
    seeds: tuple[int, ...] = (0, 1, 2)
    max_minutes: float | None = None
    eval_future_steps: int = 12
    max_steps: int | None = None
    only: tuple[str, ...] | None = None
    progress: bool = True
    threads: int = 1
    frame_heading: str = "box"
    config: Path | None = None
    dry_run: bool = False
    reproduce_lost: bool = False
    init: Path | None = None
    executor: str = "local"
    address: str | None = None


def weights_sha256(path: Path) -> str:
    """sha256 of the weights in a checkpoint or predictor file (their names, dtypes, shapes and values),
    not of the file, which also holds timings: a training repeated bit for bit has the same digest."""
    import torch
    from vip3d.safe_load import safe_torch_load
    state = safe_torch_load(path)["model"]
    digest = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous().reshape(-1)
        digest.update(f"{name} {t.dtype} {tuple(t.shape)}\n".encode())
        digest.update(t.view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


# what a retrained cell must repeat to stand for a lost one (Grid.reproduce): its weights where its record
# has their digest, else (records from before it) these outputs of the training
REPEATED = ("steps", "last_loss", "final_loss", "agents")


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:10]


def dataset_fingerprint(root: Path) -> dict:
    """What identifies a dataset for the cell hashes: its version folder and generator record."""
    from vip3d.data.tables import find_version_dir
    meta = find_version_dir(Path(root), None)
    gen = meta / "simscenes_generator.json"
    sample = meta / "sample.json"
    return {"root": str(Path(root).resolve()), "version": meta.name,
            "generator": json.loads(gen.read_text()) if gen.is_file() else None,
            "sample_bytes": sample.stat().st_size if sample.is_file() else None}


class Grid:
    """Runs cells in dependency order; a cell with a done.json is loaded, not rerun."""

    def __init__(self, opts: GridOptions):
        if opts.preset not in PRESETS:
            raise UserError(f"unknown experiments preset {opts.preset!r}; choose one of {', '.join(PRESETS)}")
        self.opts, self.preset = opts, PRESETS[opts.preset]
        if opts.frame_heading not in FRAME_HEADINGS:
            raise UserError(f"--frame-heading must be one of {', '.join(FRAME_HEADINGS)}, got {opts.frame_heading!r}")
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
        self.fingerprints = {t: dataset_fingerprint(r) for t, r in self.datasets.items()}
        self.base_cfg = self._base_cfg()
        self.cells: dict[str, dict] = {}
        self.log_lines: list[str] = []
        # (model dir, predictor sizes) -> the Table 2 predictors' training data on its tracks (the last only)
        self.tracked: dict[tuple[str, str], object] = {}
        # (model dir, dataset) -> its detector's boxes per val frame, shared by the traditional pipelines' evaluations
        self.detections: dict[tuple[str, str], dict] = {}
        self.gathering = False  # True while run() loads the finished cells of a seed not in opts.seeds
        # cell dir -> (key, fn, needs) of every cell this run has met, finished or not (Grid.reproduce)
        self.recipes: dict[str, tuple[str, object, tuple]] = {}
        self.reproduced: dict[str, str | None] = {}  # lost cell dir -> None (its files are back) or why not
        self.redrawn: set[str] = set()  # lost cell dirs whose retrain finished and differs (kept in reproduce/)
        # None: cells run in this process; else vip3d.experiments.ray_executor.RayCells, which runs them as Ray tasks
        self.executor = None

    def __getstate__(self):
        """What a Ray task gets with a cell's function: the grid without the executor and the memos."""
        return {**self.__dict__, "executor": None, "tracked": {}, "detections": {}}

    @property
    def max_steps(self) -> int | None:
        """Steps of each ViP3D training: the options', else the preset's (None: the model preset's)."""
        return self.opts.max_steps if self.opts.max_steps is not None else self.preset.max_steps

    def log(self, msg: str) -> None:
        """Print and remember a line."""
        print(msg, flush=True)
        self.log_lines.append(msg)

    # --------------------------------------------------------------------------------- caching
    def cell(self, kind: str, name: str, spec: dict, fn, needs: tuple[dict | None, ...] = ()) -> dict:
        """Run ``fn(cell_dir) -> dict`` once per spec; returns {"status", "dir", ...outputs}.

        ``needs``: the finished cells whose artifacts ``fn`` reads (their files must be here).
        """
        h = _hash(spec)
        cell_dir = self.opts.out / "cells" / f"{kind}-{name}-{h}"
        done = cell_dir / "done.json"
        key = f"{kind}/{name}"
        self.recipes[str(cell_dir)] = (key, fn, needs)
        if done.is_file():
            result = json.loads(done.read_text())
            self.cells[key] = result
            return result
        if self.executor is not None and str(cell_dir) in self.executor.failed:  # once per run, as in order
            self.cells[key] = self.executor.failed[str(cell_dir)]
            return self.cells[key]
        if self.executor is not None and (str(cell_dir) in self.executor.running or
                                          any(n is not None and n.get("status") == "pending" for n in needs)):
            self.cells[key] = {"status": "pending", "dir": str(cell_dir)}  # a Ray task runs it or what it reads
            return self.cells[key]
        if self.gathering:
            result = {"status": "not-run", "dir": str(cell_dir),
                      "reason": "its seed is not in this run's --seeds (only its finished cells are gathered)"}
            self.cells[key] = result
            return result
        if self.opts.only is not None and not any(s in key for s in self.opts.only):
            result = {"status": "not-run", "dir": str(cell_dir), "reason": "filtered out by --only"}
            self.cells[key] = result
            return result
        missing = [(c, p) for c, p in _artifacts(needs) if not Path(p).is_file()]
        tried = None
        if missing and self.opts.reproduce_lost:
            tried = next((why for why in (self.reproduce(c) for c, _ in missing) if why is not None), None)
            if tried is None and self.opts.dry_run:
                result = {"status": "to-run", "dir": str(cell_dir),
                          "reason": "after retraining " + ", ".join(sorted({c["dir"] for c, _ in missing}))
                                    + " to put back " + ", ".join(p for _, p in missing)}
                self.cells[key] = result
                return result
            missing = [(c, p) for c, p in missing if not Path(p).is_file()]
        if missing:  # a finished cell's record came with the checkout, its files did not
            lost, path = missing[0]
            if (holder := holder_of(Path(lost["dir"]))) is not None:  # another run is retraining it
                result = self.elsewhere(key, cell_dir, holder, busy=Path(lost["dir"]))
                self.cells[key] = result
                return result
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
            self.cells[key] = result
            return result
        if self.opts.dry_run:  # its dependencies are done or to run before it
            holder = holder_of(cell_dir)
            result = {"status": "to-run", "dir": str(cell_dir)} if holder is None else \
                self.elsewhere(key, cell_dir, holder)
            self.cells[key] = result
            return result
        if (holder := claim(cell_dir)) is not None:
            result = self.elsewhere(key, cell_dir, holder)
            self.cells[key] = result
            return result
        if done.is_file():  # the other process finished it just before we claimed it
            release(cell_dir)
            self.cells[key] = json.loads(done.read_text())
            return self.cells[key]
        write_json_atomic(cell_dir / "cell.json", {"kind": kind, "name": name, "spec": spec})
        self.log(f"[experiments] {key} ...")
        if self.executor is not None:  # the lock stays this process's until the task's record is written
            self.cells[key] = self.executor.submit(key, cell_dir, fn)
            return self.cells[key]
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

    def reproduce(self, lost: dict) -> str | None:
        """Retrain a finished cell whose files are not here into ``<its dir>/reproduce`` and, if the
        retrain repeats it (REPEATED), put its files where its record says; None when they are back (a
        dry run: when they would be tried), else why not. A cell that no finished cell read (e.g. a
        predictor whose evaluation was blocked) has nothing to stay consistent with: a retrain that
        differs becomes the cell, its record replaced. Once per cell and run."""
        where = lost["dir"]
        if where in self.reproduced:
            return self.reproduced[where]
        recipe = self.recipes.get(where)
        if recipe is None:
            return "this grid does not compute that cell"
        key, fn, needs = recipe
        for c, p in _artifacts(needs):  # what it reads first (Table 2's predictors read a model)
            if not Path(p).is_file() and (why := self.reproduce(c)) is not None:
                self.reproduced[where] = f"it reads {p}, not reproduced either: {why}"
                return self.reproduced[where]
        if self.opts.dry_run:
            return None
        import shutil

        import torch
        scratch = Path(where) / "reproduce"
        if claim(Path(where)) is not None:  # the reader finds the holder and leaves it (Grid.cell)
            return "another process is retraining it"
        threads, before = int(lost.get("threads") or self.opts.threads), torch.get_num_threads()
        self.log(f"[experiments] {key}: its files are not here; retraining it in {scratch} ({threads} threads) ...")
        t0 = time.perf_counter()
        torch.set_num_threads(threads)
        try:
            out = fn(scratch)
        except Exception as err:  # noqa: BLE001 - the reader is blocked with the reason, the grid goes on
            self.reproduced[where] = f"retraining it failed: {type(err).__name__}: {err}"
            return self.reproduced[where]
        finally:
            torch.set_num_threads(before)
            release(Path(where))
        seconds = time.perf_counter() - t0
        fields = ["weights_sha256"] if "weights_sha256" in lost else [k for k in REPEATED if k in lost]
        differ = [f"{k} {out.get(k)!r} instead of {lost[k]!r}" for k in fields if out.get(k) != lost[k]]
        unread = not any((d / "done.json").is_file() for d in users_of(self.opts.out / "cells", where))
        if (not fields or differ) and unread:
            record = {"status": "done", "dir": where, "seconds": seconds, **out,
                      "replaced": {k: lost.get(k) for k in ("seconds", *fields)}}
            for k in ("checkpoint", "predictor"):
                if out.get(k):
                    Path(out[k]).replace(Path(where) / Path(out[k]).name)
                    record[k] = str(Path(where) / Path(out[k]).name)
            shutil.rmtree(scratch)
            write_json_atomic(Path(where) / "done.json", record)
            lost.clear()
            lost.update(record)  # the callers hold this dict: they read the new files
            self.cells[key] = record
            self.log(f"[experiments] {key}: retrained in {seconds:.0f} s, another draw ({'; '.join(differ) or 'no record to check'}); "
                     "no finished cell read the lost one, so this one replaces it")
            self.reproduced[where] = None
            return None
        if not fields or differ:
            self.redrawn.add(where)
            self.reproduced[where] = (f"retrained in {scratch} with {threads} threads, it has "
                                      f"{'; '.join(differ) or 'nothing its record can be checked against'}: "
                                      "another draw, not the files its readers used")
            self.log(f"[experiments] {key}: {self.reproduced[where]}")
            return self.reproduced[where]
        for k in ("checkpoint", "predictor"):
            if lost.get(k):
                Path(out[k]).replace(lost[k])
        shutil.rmtree(scratch)
        lost.update({k: out[k] for k in ("threads", "weights_sha256") if k in out and k not in lost})
        lost["reproduced"] = {"seconds": seconds, "threads": threads, "checked": fields}
        write_json_atomic(Path(where) / "done.json", lost)
        self.cells[key] = lost
        self.log(f"[experiments] {key}: retrained in {seconds:.0f} s, the same {', '.join(fields)}; its files are back")
        self.reproduced[where] = None
        return None

    def skipped(self, key: str, status: str, reason: str | None) -> dict:
        """The record of a cell that cannot run because a cell it reads did not ("not-run" / "failed")."""
        result = {"status": status, "reason": reason}
        self.cells[key] = result
        return result

    # --------------------------------------------------------------------------------- cells
    def _base_cfg(self):
        """The model preset with ``GridOptions.config`` over it (read once: a bad file fails here)."""
        cfg = get_preset(self.preset.model_preset)
        return cfg if self.opts.config is None else load_config(self.opts.config, cfg)

    def model_cfg(self, variant: str):
        """ViP3DConfig of a model variant: "<allocentric|egocentric>-<regression|goal|heatmap>"."""
        frame, decoder = variant.split("-")
        cfg = self.base_cfg
        if decoder not in DecoderKind._value2member_map_:
            raise UserError(f"vip3d.config.DecoderKind has no {decoder!r} member: the {decoder} decoder "
                            "(vip3d/model/decoders/) is not wired into build_decoder yet")
        pred = replace(cfg.model.prediction, frame=PredictionFrame(frame), decoder=DecoderKind(decoder))
        return replace(cfg, model=replace(cfg.model, prediction=pred))

    def train_model(self, variant: str, data: str, seed: int) -> dict:
        """A trained ViP3D checkpoint (cell "model")."""
        opts = self.opts
        try:
            cfg = self.model_cfg(variant)
        except UserError as err:
            result = {"status": "failed", "reason": str(err)}
            self.cells[f"model/{variant}-{data}-s{seed}"] = result
            return result
        # the fields off their defaults: a field added later (at its default, the old behaviour) does
        # not change the hash, so finished cells are found again by later versions
        max_steps = self.max_steps
        spec = {"config": changed_fields(cfg), "max_steps": max_steps, "max_minutes": opts.max_minutes,
                "data": self.fingerprints[data], "seed": seed}
        if opts.init is not None:
            from vip3d.weights import file_sha256
            spec["init"] = file_sha256(opts.init)

        def run(cell_dir: Path) -> dict:
            from vip3d.checkpoint import CHECKPOINT
            from vip3d.train import TrainRun, train
            resume = (cell_dir / CHECKPOINT).is_file()
            summary = train(TrainRun(self.datasets[data], cfg, cell_dir, seed=seed, resume=resume,
                                     max_steps=max_steps, max_minutes=opts.max_minutes,
                                     init=None if resume else opts.init))
            import torch
            return {"checkpoint": str(cell_dir / CHECKPOINT), "steps": summary["step"],
                    "last_loss": summary["last"].get("loss"), "threads": torch.get_num_threads(),
                    "train_seconds": summary["elapsed_s"],  # "seconds" is this run's: a resume's is short
                    "weights_sha256": weights_sha256(cell_dir / CHECKPOINT)}

        return self.cell("model", f"{variant}-{data}-s{seed}", spec, run)

    def train_predictor(self, kind: str, data: str, seed: int, model: dict | None = None) -> dict:
        """A trajectory-predictor checkpoint. kind: "gt-<frame>-<decoder>" or "tracks" / "tracks+queries"."""
        from vip3d.baselines.predictor import save_predictor, train_predictor
        pcfg = self.preset.predictor
        if kind.startswith("gt-"):
            _, frame, decoder = kind.split("-")
            pcfg = replace(pcfg, frame=frame, decoder=decoder)
        elif model is None or model.get("status") == "not-run":
            return self.skipped(f"predictor/{kind}-{data}-s{seed}", "not-run", "needs the ViP3D model, which is not run")
        elif model.get("status") == "pending":  # a Ray task trains it
            return self.skipped(f"predictor/{kind}-{data}-s{seed}", "pending", None)
        elif model.get("status") not in ("done", "to-run"):
            return self.skipped(f"predictor/{kind}-{data}-s{seed}", "failed",
                                f"needs the ViP3D model, which did not train: {model.get('reason')}")
        spec = {"kind": kind, "predictor": asdict(pcfg), "train": asdict(self.preset.predictor_train),
                "data": self.fingerprints[data], "seed": seed, "match_m": self.preset.track_match_threshold_m,
                "model": None if model is None else model["dir"]}

        def run(cell_dir: Path) -> dict:
            from vip3d.data.ground_truth import GroundTruth
            gt = GroundTruth(self.datasets[data], future_steps=pcfg.future_steps)
            cfg_used = pcfg
            if kind.startswith("gt-"):
                from vip3d.baselines.inputs import gt_training_batch
                batch = gt_training_batch(gt, "train", pcfg)
            else:
                from vip3d.baselines.pipelines import tracked_training_batch
                from vip3d.checkpoint import load_checkpoint
                vip, vcfg = load_checkpoint(model["checkpoint"])
                use_q = kind == "tracks+queries"
                cfg_used = replace(pcfg, query_dim=vcfg.model.head.hidden_dim if use_q else 0)
                # both Table 2 predictors learn from the same tracks: ViP3D runs over the train split once
                key = (model["dir"], json.dumps(asdict(pcfg), sort_keys=True))
                if key not in self.tracked:
                    self.tracked = {key: tracked_training_batch(
                        vip, vcfg, gt.reader, gt, "train", replace(pcfg, query_dim=vcfg.model.head.hidden_dim),
                        True, self.preset.track_match_threshold_m, progress=self.opts.progress)}
                batch = self.tracked[key] if use_q else replace(self.tracked[key], query=None)
            net, info = train_predictor(batch, cfg_used, self.preset.predictor_train, seed=seed)
            import torch
            save_predictor(cell_dir / "predictor.pt", net, info)
            return {"predictor": str(cell_dir / "predictor.pt"), **info, "threads": torch.get_num_threads(),
                    "weights_sha256": weights_sha256(cell_dir / "predictor.pt")}

        return self.cell("predictor", f"{kind}-{data}-s{seed}", spec, run, needs=(model,))

    def evaluate(self, method: str, model: dict, predictor: dict | None, data: str, seed: int, label: str) -> dict:
        """Predict + eval on val: all agents and, when the dataset has cues, the cue subsets."""
        key = f"eval/{label}-{data}-s{seed}"
        for dep in (model, predictor):
            if dep is not None and dep.get("status") in ("not-run", "pending"):
                return self.skipped(key, dep["status"], dep.get("reason"))
            if dep is not None and dep.get("status") not in ("done", "to-run"):
                return self.skipped(key, "failed", f"a dependency did not finish: {dep.get('reason')}")
        spec = {"method": method, "model": model["dir"], "predictor": None if predictor is None else predictor["dir"],
                "data": self.fingerprints[data], "future_steps": self.opts.eval_future_steps}
        # the traditional pipelines' predictor frame (GridOptions.frame_heading); in the spec only off
        # the default, so the cells of a grid run before the option are found again
        heading = self.opts.frame_heading if method.startswith("traditional-") else "box"
        if heading != "box":
            spec["frame_heading"] = heading
        subsets = self.subsets(data)

        def run(cell_dir: Path) -> dict:
            from vip3d.predict import PredictRun, predict
            results = cell_dir / "results.json"
            memo = None
            if method.startswith("traditional-"):  # the 5 traditional evaluations of a model run its detector once
                key = (model["dir"], data)
                if key not in self.detections:
                    self.detections = {key: {}}
                memo = self.detections[key]
            summary = predict(PredictRun(Path(model["checkpoint"]), self.datasets[data], results, "val", method,
                                         None if predictor is None else Path(predictor["predictor"]),
                                         progress=self.opts.progress, frame_heading=heading, detections=memo))
            out = jsonable({"predict": summary, **self.subset_metrics(results, data, subsets)}, nan=None)
            write_json_atomic(cell_dir / "metrics.json", out)
            return out

        name = f"{label}-{data}-s{seed}"
        result = self.cell("eval", name, spec, run, needs=(model, predictor))
        missing = [s for s in subsets if s not in result]
        results = Path(result.get("dir", "")) / "results.json"
        if result.get("status") == "done" and missing and results.is_file() and not self.opts.dry_run:
            # finished before these subsets existed: scoring its results file again takes a second
            result = {**result, **jsonable(self.subset_metrics(results, data, missing), nan=None)}
            write_json_atomic(results.parent / "done.json", result)
            write_json_atomic(results.parent / "metrics.json", {k: result[k] for k in ("predict", *subsets)})
            self.cells[f"eval/{name}"] = result
        return result

    def subsets(self, data: str) -> tuple[str, ...]:
        """The vip3d.evaluate subsets a dataset can be scored on (the cue subsets need its cue records)."""
        from vip3d.data.tables import find_version_dir
        has_cues = (find_version_dir(self.datasets[data], None) / "simscenes_cues.json").is_file()
        return SUBSETS if has_cues else ("all",)

    def subset_metrics(self, results: Path, data: str, subsets: tuple[str, ...] | list[str]) -> dict:
        """{subset: `vip3d eval` metrics} of a results file on the val split of dataset ``data``."""
        from vip3d.data.ground_truth import GroundTruth
        from vip3d.evaluate import EvalConfig, evaluate
        from vip3d.metrics.results_file import load_results
        gt = GroundTruth(self.datasets[data], future_steps=self.opts.eval_future_steps)
        res = load_results(results)
        return {s: evaluate(res, gt, "val", EvalConfig(future_steps=self.opts.eval_future_steps, subset=s))
                for s in subsets}

    # --------------------------------------------------------------------------------- the grid
    def table_seeds(self) -> tuple[int, ...]:
        """The seeds of the tables: this run's, and those of the tables already in ``out`` (a dry run: this run's)."""
        seeds = set(self.opts.seeds)
        previous = self.opts.out / "experiments.json"
        if previous.is_file() and not self.opts.dry_run:
            try:
                seeds |= {int(s) for s in json.loads(previous.read_text())["seeds"]}
            except (ValueError, KeyError, TypeError) as err:  # tables are derived: say so and write them anew
                self.log(f"[experiments] {previous}: not an experiments report ({type(err).__name__}: {err}); "
                         f"its tables are written anew over --seeds {' '.join(map(str, self.opts.seeds))}")
        return tuple(sorted(seeds))

    def run(self) -> dict:
        """Every cell of every seed, then the tables. With a Ray executor the grid is walked again each
        time a task ends: finished cells load, cells whose inputs are now there are submitted."""
        seeds, rows = self.walk()
        while self.executor is not None and self.executor.running:
            self.executor.finish_one(self)
            self.cells = {}
            seeds, rows = self.walk()
        if self.opts.dry_run:
            return {"cells": self.cells}
        return self.tables(seeds, rows)

    def walk(self) -> tuple[tuple[int, ...], dict[str, dict[int, dict]]]:
        """Meet every cell in dependency order (running, loading or submitting it); the seeds and rows."""
        rows: dict[str, dict[int, dict]] = {}  # row -> seed -> eval cell

        def add(row: str, result: dict) -> None:  # under the loop's current seed
            rows.setdefault(row, {})[seed] = result

        seeds = self.table_seeds()
        for seed in seeds:
            self.gathering = seed not in self.opts.seeds
            for data in self.datasets:
                # every cell that reads the default model's checkpoint runs right after it: a checkpoint
                # stays on the machine that trained it (git keeps the cells' records only), so a grid
                # continued elsewhere could not compute them; each other model needs only its own evaluation
                base = self.train_model("allocentric-regression", data, seed)
                gt_alloc = self.train_predictor("gt-allocentric-regression", data, seed)
                suffix = "" if data == "cues" else "@hidden"
                add("vip3d" + suffix, self.evaluate("vip3d", base, None, data, seed, "vip3d"))
                add("traditional-kf" + suffix, self.evaluate("traditional-kf", base, gt_alloc, data, seed,
                                                            "traditional-kf"))
                add("traditional-centerpoint" + suffix, self.evaluate("traditional-centerpoint", base, gt_alloc,
                                                                     data, seed, "traditional-centerpoint"))
                if data != "cues":
                    continue
                for variant, row in OTHER_MODELS:
                    pred = self.train_predictor(f"gt-{variant}", data, seed)
                    add(f"traditional-{row}", self.evaluate("traditional-centerpoint", base, pred, data, seed,
                                                            f"traditional-centerpoint-{row}"))
                for kind, method in (("tracks", "trajectories"), ("tracks+queries", "trajectories+queries")):
                    pred = self.train_predictor(kind, data, seed, model=base)
                    add(method, self.evaluate(method, base, pred, data, seed, method))
                for variant, row in OTHER_MODELS:
                    model = self.train_model(variant, data, seed)
                    add(f"vip3d-{row}", self.evaluate("vip3d", model, None, data, seed, f"vip3d-{row}"))
        self.gathering = False
        return seeds, rows

    def tables(self, seeds: tuple[int, ...], rows: dict[str, dict[int, dict]]) -> dict:
        """Write experiments.json and tables.md from the eval cells of ``rows``; the report."""
        summary = {name: summarise(list(results.values())) for name, results in rows.items()}
        report = {"preset": self.opts.preset, "seeds": list(seeds), "run_seeds": list(self.opts.seeds),
                  "datasets": {t: str(r) for t, r in self.datasets.items()},
                  "max_steps": self.max_steps, "max_minutes": self.opts.max_minutes,
                  "eval_future_steps": self.opts.eval_future_steps, "frame_heading": self.opts.frame_heading,
                  "config": None if self.opts.config is None else {"path": str(self.opts.config),
                                                                   "changed": changed_fields(self.base_cfg)},
                  "rows": summary, "outcomes": expected_outcomes(rows), "cells": self.cells}
        self.opts.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.opts.out / "experiments.json", jsonable(report, nan=None))
        tables = format_tables(summary, report)
        (self.opts.out / "tables.md").write_text(tables)
        return report


def run_cell(fn, cell_dir: Path) -> tuple[str, object, float]:
    """``fn(cell_dir)`` as (status, value, seconds): ("done", outputs), ("user-error", message) or
    ("error", (reason, traceback)); in this process or in a Ray worker (vip3d.experiments.ray_executor)."""
    t0 = time.perf_counter()
    try:
        return "done", fn(cell_dir), time.perf_counter() - t0
    except UserError as err:
        return "user-error", str(err), time.perf_counter() - t0
    except Exception as err:  # noqa: BLE001 - the grid goes on; Grid.finish writes the trace to the cell
        return "error", (f"{type(err).__name__}: {err}", traceback.format_exc()), time.perf_counter() - t0


def format_plan(cells: dict[str, dict]) -> str:
    """A dry run's cells: how many are done, then each one to run or blocked (with what blocks it)."""
    by = {s: [k for k, c in cells.items() if c.get("status") == s] for s in ("done", "to-run", "failed", "not-run")}
    lines = [f"{len(by['done'])} done, {len(by['to-run'])} to run, {len(by['failed'])} blocked, "
             f"{len(by['not-run'])} not run (filtered out by --only, computed by another process, or reading a cell that is)"]
    lines += [f"  to run   {k}" + (f" ({cells[k]['reason']})" if cells[k].get("reason") else "") for k in by["to-run"]]
    lines += [f"  blocked  {k}: {cells[k].get('reason')}" for k in by["failed"]]
    return "\n".join(lines)


def _artifacts(cells: tuple[dict | None, ...]) -> list[tuple[dict, str]]:
    """(cell, file) of the files finished ``cells`` wrote for later cells (checkpoint, predictor)."""
    return [(c, c[k]) for c in cells if c is not None and c.get("status") == "done"
            for k in ("checkpoint", "predictor") if c.get(k)]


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


def run_experiments(opts: GridOptions) -> dict:
    """Run (or resume) the grid of ``opts`` and write its tables."""
    import torch
    torch.set_num_threads(opts.threads)
    grid = Grid(opts)
    if opts.executor != "ray" or opts.dry_run:
        return grid.run()
    from vip3d.experiments.ray_executor import RayCells
    with RayCells(opts.address, opts.threads) as cells:
        grid.executor = cells
        return grid.run()
