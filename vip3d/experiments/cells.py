"""The kinds of cell of `vip3d experiments`: what each computes and the spec that names it.

  model      ViP3D trained end to end (vip3d.train): a model variant on a dataset and seed, optionally
             of a flavour (MODEL_FLAVOURS: the cue-attribute loss kept on, or started from the
             perception weights trained without cue supervision)
  detector   the traditional pipelines' detector: the grid's perception weights fine-tuned as a
             single-frame detector (`vip3d train --stage perception`) for the ViP3D models' steps at
             their learning rates, with the detection losses alone (and the cue-attribute loss where
             the weights have a cue head: the attributes are a detector output the cue-reading
             predictor reads); a grid from scratch (no ``init``) runs its pipelines on the default
             model's detector
  predictor  a trajectory-only predictor (vip3d.baselines.predictor) on GT trajectories of the train
             split ("gt-<frame>-<decoder>") or on a ViP3D model's tracks ("tracks", "tracks+queries")
  eval       `vip3d predict` + `vip3d eval` of a pipeline on val: all agents and the cue subsets

A spec holds only what defines the cell (config fields off their defaults, dataset fingerprint,
seed, the directories of the cells it reads), so finished cells are found again by later versions.
"""
from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import torch

from vip3d.baselines import pipelines
from vip3d.baselines.inputs import gt_training_batch
from vip3d.baselines.predictor import save_predictor
from vip3d.baselines.predictor import train_predictor as fit_predictor
from vip3d.checkpoint import CHECKPOINT, load_checkpoint
from vip3d.config import DecoderKind, PredictionFrame, ViP3DConfig, changed_fields, perception_stage
from vip3d.data.ground_truth import GroundTruth
from vip3d.data.tables import find_version_dir
from vip3d.errors import UserError
from vip3d.evaluate import METRICS_VERSION, SUBSETS, EvalConfig, evaluate
from vip3d.experiments.cache import CellCache
from vip3d.experiments.lost import weights_sha256
from vip3d.experiments.options import ExperimentPreset, GridOptions
from vip3d.files import write_json_atomic
from vip3d.jsonable import jsonable
from vip3d.metrics.results_file import load_results
from vip3d.predict import PredictRun, predict
from vip3d.train import TrainRun, train
from vip3d.weights import file_sha256, read_weights


#: keyframes of cue attributes the cue-reading predictor averages (PredictorConfig.cue_frames): with
#: SimScenes' blink (0.8 s period, 0.55 duty) and 2 Hz keyframes any 3 in a row hold a lit one; 4 is
#: the predictor's past
CUE_FRAMES = 4

#: flavour -> what it changes of a ViP3D model of the grid (a model cell "<variant>+<flavour>")
MODEL_FLAVOURS = {
    "cue-loss": "the cue-attribute head and its loss kept on while fine-tuning (HeadConfig.cue_head)",
    "no-cue-init": "started from the perception weights trained without cue supervision (GridOptions.init_no_cues)",
    "lamp-window": "the cue loss kept on, and each lamp keypoint searching a window of the finest FPN level "
                   "(HeadConfig.lamp_window = LAMP_WINDOW)",
}
#: the lamp-window flavour's half-side [cells of the stride-4 level]: +-8 px, about a detected car's
#: lamp-point error at 15-30 m (benchmarks/lamp_features.py)
LAMP_WINDOW = 2


class GridCells:
    """Makes the grid's cells (through ``cache``) from its options, preset, datasets and base config."""

    def __init__(self, opts: GridOptions, preset: ExperimentPreset, datasets: dict[str, Path],
                 fingerprints: dict[str, dict], base_cfg: ViP3DConfig, cache: CellCache):
        self.opts, self.preset, self.datasets, self.fingerprints = opts, preset, datasets, fingerprints
        self.base_cfg, self.cache = base_cfg, cache
        # (model dir, predictor sizes) -> the Table 2 predictors' training data on its tracks (the last only)
        self.tracked: dict[tuple[str, str], object] = {}
        # (model dir, dataset) -> its detector's boxes per val frame, shared by the traditional pipelines' evaluations
        self.detections: dict[tuple[str, str], dict] = {}

    def __getstate__(self):
        """What a Ray task gets with a cell's function: no memos."""
        return {**self.__dict__, "tracked": {}, "detections": {}}

    @property
    def max_steps(self) -> int | None:
        """Steps of each ViP3D training: the options', else the preset's (None: the model preset's)."""
        return self.opts.max_steps if self.opts.max_steps is not None else self.preset.max_steps

    def model_cfg(self, variant: str) -> ViP3DConfig:
        """ViP3DConfig of a model variant: "<allocentric|egocentric>-<regression|goal|heatmap>"."""
        frame, decoder = variant.split("-")
        cfg = self.base_cfg
        if decoder not in DecoderKind._value2member_map_:
            raise UserError(f"vip3d.config.DecoderKind has no {decoder!r} member: the {decoder} decoder "
                            "(vip3d/model/decoders/) is not wired into build_decoder yet")
        pred = replace(cfg.model.prediction, frame=PredictionFrame(frame), decoder=DecoderKind(decoder))
        return replace(cfg, model=replace(cfg.model, prediction=pred))

    def train_model(self, variant: str, data: str, seed: int, flavour: str | None = None) -> dict:
        """A trained ViP3D checkpoint (cell "model"); ``flavour``: one of MODEL_FLAVOURS, or None."""
        opts = self.opts
        name = f"{variant}{'' if flavour is None else '+' + flavour}-{data}-s{seed}"
        try:
            cfg = self.model_cfg(variant)
        except UserError as err:
            result = {"status": "failed", "reason": str(err)}
            self.cache.cells[f"model/{name}"] = result
            return result
        init = opts.init
        if flavour == "cue-loss":
            cfg = replace(cfg, model=replace(cfg.model, head=replace(cfg.model.head, cue_head=True)))
        elif flavour == "lamp-window":
            if opts.init is None or not read_weights(opts.init)[1].model.head.keypoints:
                return self.cache.skipped(f"model/{name}", "failed",
                                          "needs perception weights whose head samples keypoints (model.head.keypoints)")
            head = replace(cfg.model.head, cue_head=True, keypoints=True, lamp_window=LAMP_WINDOW)
            cfg = replace(cfg, model=replace(cfg.model, head=head))
        elif flavour == "no-cue-init":
            if opts.init is None or opts.init_no_cues is None:
                return self.cache.skipped(f"model/{name}", "not-run",
                                          "needs perception weights trained without cue supervision (--init-no-cues)")
            init = opts.init_no_cues
        elif flavour is not None:
            raise ValueError(f"unknown model flavour {flavour!r}; one of {', '.join(MODEL_FLAVOURS)}")
        return self.cache.cell("model", name, self.training_spec(cfg, data, seed, init),
                               self.training(cfg, data, seed, init))

    def train_detector(self, data: str, seed: int, base: dict) -> dict:
        """The traditional pipelines' detector (cell "detector"); ``base``, the default model, where the
        grid has no perception weights to start from (its pipelines run that model's detector)."""
        if self.opts.init is None:
            return base
        cfg = self.model_cfg("allocentric-regression")
        # the cue head where the weights have one (the cue-reading predictor reads it)
        head = replace(cfg.model.head, cue_head=read_weights(self.opts.init)[1].model.head.cue_head)
        cfg = perception_stage(replace(cfg, model=replace(cfg.model, head=head)))
        return self.cache.cell("detector", f"{data}-s{seed}", self.training_spec(cfg, data, seed, self.opts.init),
                               self.training(cfg, data, seed, self.opts.init))

    def training_spec(self, cfg: ViP3DConfig, data: str, seed: int, init: Path | None) -> dict:
        """The spec of a training cell: the config's fields off their defaults (a field added later, at
        its default, the old behaviour, does not change the hash, so finished cells are found again by
        later versions), its steps, data, seed and the perception weights it starts from."""
        spec = {"config": changed_fields(cfg), "max_steps": self.max_steps, "max_minutes": self.opts.max_minutes,
                "data": self.fingerprints[data], "seed": seed}
        if init is not None:
            spec["init"] = file_sha256(init)
            spec["init_lr_scale"] = TrainRun.init_lr_scale  # the default of every --init run of the grid
            if self.opts.feature_cache is not None:
                spec["frozen_backbone"] = True
        return spec

    def training(self, cfg: ViP3DConfig, data: str, seed: int, init: Path | None):
        """The function of a training cell: train (or resume) in the cell's directory."""
        max_steps, max_minutes = self.max_steps, self.opts.max_minutes
        feature_cache = None if init is None else self.opts.feature_cache

        def run(cell_dir: Path) -> dict:
            resume = (cell_dir / CHECKPOINT).is_file()
            summary = train(TrainRun(self.datasets[data], cfg, cell_dir, seed=seed, resume=resume,
                                     max_steps=max_steps, max_minutes=max_minutes,
                                     init=None if resume else init, progress=self.opts.progress,
                                     feature_cache=feature_cache))
            return {"checkpoint": str(cell_dir / CHECKPOINT), "steps": summary["step"],
                    "last_loss": summary["last"].get("loss"), "threads": torch.get_num_threads(),
                    "train_seconds": summary["elapsed_s"],  # "seconds" is this run's: a resume's is short
                    "weights_sha256": weights_sha256(cell_dir / CHECKPOINT)}

        return run

    def train_predictor(self, kind: str, data: str, seed: int, model: dict | None = None) -> dict:
        """A trajectory-predictor checkpoint. kind: "gt-<frame>-<decoder>" or "tracks" / "tracks+queries"."""
        key = f"predictor/{kind}-{data}-s{seed}"
        pcfg = self.preset.predictor
        if kind.startswith("gt-"):
            variant, _, cues = kind.removeprefix("gt-").partition("+")  # "+cues": the cue-reading predictor
            frame, decoder = variant.split("-")
            pcfg = replace(pcfg, frame=frame, decoder=decoder, cue_frames=CUE_FRAMES if cues else 0)
        elif model is None or model.get("status") == "not-run":
            return self.cache.skipped(key, "not-run", "needs the ViP3D model, which is not run")
        elif model.get("status") == "pending":  # a Ray task trains it
            return self.cache.skipped(key, "pending", None)
        elif model.get("status") not in ("done", "to-run"):
            return self.cache.skipped(key, "failed", f"needs the ViP3D model, which did not train: {model.get('reason')}")
        predictor = asdict(pcfg)
        if not predictor["cue_frames"]:  # a field added later, at its default: the cells from before it are found
            del predictor["cue_frames"]
        spec = {"kind": kind, "predictor": predictor, "train": asdict(self.preset.predictor_train),
                "data": self.fingerprints[data], "seed": seed, "match_m": self.preset.track_match_threshold_m,
                "model": None if model is None else model["dir"]}

        def run(cell_dir: Path) -> dict:
            gt = GroundTruth(self.datasets[data], future_steps=pcfg.future_steps)
            batch, cfg_used = (gt_training_batch(gt, "train", pcfg), pcfg) if kind.startswith("gt-") else \
                self.tracks_batch(kind, model, gt, pcfg)
            net, info = fit_predictor(batch, cfg_used, self.preset.predictor_train, seed=seed)
            save_predictor(cell_dir / "predictor.pt", net, info)
            return {"predictor": str(cell_dir / "predictor.pt"), **info, "threads": torch.get_num_threads(),
                    "weights_sha256": weights_sha256(cell_dir / "predictor.pt")}

        return self.cache.cell("predictor", f"{kind}-{data}-s{seed}", spec, run, needs=(model,))

    def tracks_batch(self, kind: str, model: dict, gt: GroundTruth, pcfg):
        """The training data (and predictor config) of a Table 2 predictor on the ViP3D model's tracks
        of the train split; both predictors learn from one run of ViP3D over it."""
        vip, vcfg = load_checkpoint(model["checkpoint"])
        use_q = kind == "tracks+queries"
        cfg_used = replace(pcfg, query_dim=vcfg.model.head.hidden_dim if use_q else 0)
        key = (model["dir"], json.dumps(asdict(pcfg), sort_keys=True))
        if key not in self.tracked:
            self.tracked = {key: pipelines.tracked_training_batch(
                vip, vcfg, gt.reader, gt, "train", replace(pcfg, query_dim=vcfg.model.head.hidden_dim),
                True, self.preset.track_match_threshold_m, progress=self.opts.progress)}
        return (self.tracked[key] if use_q else replace(self.tracked[key], query=None)), cfg_used

    def evaluate(self, method: str, model: dict, predictor: dict | None, data: str, seed: int, label: str) -> dict:
        """Predict + eval on val: all agents and, when the dataset has cues, the cue subsets."""
        key = f"eval/{label}-{data}-s{seed}"
        for dep in (model, predictor):
            if dep is not None and dep.get("status") in ("not-run", "pending"):
                return self.cache.skipped(key, dep["status"], dep.get("reason"))
            if dep is not None and dep.get("status") not in ("done", "to-run"):
                return self.cache.skipped(key, "failed", f"a dependency did not finish: {dep.get('reason')}")
        spec = {"method": method, "model": model["dir"], "predictor": None if predictor is None else predictor["dir"],
                "data": self.fingerprints[data], "future_steps": self.opts.eval_future_steps}
        # the traditional pipelines' predictor frame (GridOptions.frame_heading); in the spec only off
        # the default, so the cells of a grid run before the option are found again
        heading = self.opts.frame_heading if method.startswith("traditional-") else "box"
        if heading != "box":
            spec["frame_heading"] = heading
        subsets = self.subsets(data)

        def run(cell_dir: Path) -> dict:
            results = cell_dir / "results.json"
            memo = None
            if method.startswith("traditional-"):  # the 5 traditional evaluations of a model run its detector once
                if (model["dir"], data) not in self.detections:
                    self.detections = {(model["dir"], data): {}}
                memo = self.detections[model["dir"], data]
            summary = predict(PredictRun(Path(model["checkpoint"]), self.datasets[data], results, "val", method,
                                         None if predictor is None else Path(predictor["predictor"]),
                                         progress=self.opts.progress, frame_heading=heading, detections=memo))
            out = jsonable({"predict": summary, **self.subset_metrics(results, data, subsets)}, nan=None)
            write_json_atomic(cell_dir / "metrics.json", out)
            return out

        result = self.cache.cell("eval", f"{label}-{data}-s{seed}", spec, run, needs=(model, predictor))
        return self.rescore(result, key, data, subsets)

    def rescore(self, result: dict, key: str, data: str, subsets: tuple[str, ...]) -> dict:
        """An eval cell finished before some of ``subsets`` existed, or scored by an older evaluator
        (``METRICS_VERSION``), with them scored by this one: scoring its results file again takes
        seconds, not a prediction (its done.json and metrics.json rewritten)."""
        missing = [s for s in subsets if s not in result
                   or result[s].get("meta", {}).get("metrics_version", 0) < METRICS_VERSION]
        results = Path(result.get("dir", "")) / "results.json"
        if result.get("status") != "done" or not missing or not results.is_file() or self.opts.dry_run:
            return result
        result = {**result, **jsonable(self.subset_metrics(results, data, missing), nan=None)}
        write_json_atomic(results.parent / "done.json", result)
        write_json_atomic(results.parent / "metrics.json", {k: result[k] for k in ("predict", *subsets)})
        self.cache.cells[key] = result
        return result

    def subsets(self, data: str) -> tuple[str, ...]:
        """The vip3d.evaluate subsets a dataset can be scored on (the cue subsets need its cue records)."""
        has_cues = (find_version_dir(self.datasets[data], None) / "simscenes_cues.json").is_file()
        return SUBSETS if has_cues else ("all",)

    def subset_metrics(self, results: Path, data: str, subsets: tuple[str, ...] | list[str]) -> dict:
        """{subset: `vip3d eval` metrics} of a results file on the val split of dataset ``data``."""
        gt = GroundTruth(self.datasets[data], future_steps=self.opts.eval_future_steps)
        res = load_results(results)
        return {s: evaluate(res, gt, "val", EvalConfig(future_steps=self.opts.eval_future_steps, subset=s))
                for s in subsets}
