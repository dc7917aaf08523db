"""`vip3d predict`: run a method online over every scene of a split and write the results JSON.

Online and streaming, as the paper evaluates: the frames of each scene are fed one at a time in time
order, and whatever a method remembers lives in its own state (ViP3D: the track queries only),
reset at every scene start. Each frame's ego-frame output is converted to the global frame with the
sample's float64 ego pose (``vip3d.global_frame``) and the file is written atomically
(``vip3d/metrics/results_file.py`` documents the format).

Methods (``METHODS``):
    vip3d                    ViP3D end to end (StreamingInference)
    traditional-kf           the same checkpoint's detector -> Kalman-filter tracker -> trajectory-only
                             predictor (vip3d/baselines/)
    traditional-centerpoint  ... -> CenterPoint-style greedy velocity tracker -> trajectory-only predictor
    trajectories             ViP3D's tracks -> predictor on the tracked past trajectories (Table 2)
    trajectories+queries     ViP3D's tracks -> predictor on trajectories + the (detached) agent queries
    detections               the checkpoint's detector frame by frame with no track carried over: every
                             query scoring >= DETECTION_MIN_SCORE with the model's own trajectories (what
                             detection mAP is measured on: the tracks' birth threshold would cap recall)
The four in ``NEEDS_PREDICTOR`` need ``predictor``: a checkpoint of ``vip3d.baselines.predictor`` trained by
``vip3d experiments`` (or ``train_predictor``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Protocol

import numpy as np
from tqdm import tqdm

from vip3d.config import FRAME_HEADINGS, Stage, apply_set, parse_set
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import nonempty_split
from vip3d.errors import UserError
from vip3d.global_frame import frame_prediction_to_global
from vip3d.metrics.results_file import ResultsFile, SamplePredictions, save_results
from vip3d.output_paths import check_output_file

METHODS = ("vip3d", "traditional-kf", "traditional-centerpoint", "trajectories", "trajectories+queries", "detections")
NEEDS_PREDICTOR = ("traditional-kf", "traditional-centerpoint", "trajectories", "trajectories+queries")
DETECTION_MIN_SCORE = 0.05  # like nuScenes detection submissions: low-score boxes only add to the PR curve
RULES_PREFIX = "model.track_rules."  # the only config keys `vip3d predict --set` may change


@dataclass(frozen=True)
class PredictRun:
    """One `vip3d predict` invocation.

    Attributes:
        checkpoint: ViP3D checkpoint (run_dir/checkpoint.pt).
        data_dir: dataset root.
        out: results JSON to write.
        split: split whose scenes are run.
        method: one of METHODS.
        predictor: trajectory-predictor checkpoint (methods other than vip3d).
        device: torch device.
        scenes: run only these scene names (None: the whole split).
        shard: (I, N): only the scenes i % N == I of those (in split order), a part of the results
            for another process to run the rest; `vip3d eval --results PART...` scores the parts as
            one file (``merge_results``). None: all of them.
        progress: show a progress bar.
        track_scores: (birth, min) detection scores of the traditional pipelines' Kalman /
            CenterPoint tracker (None: the checkpoint's tracker birth_score and miss_score). Their
            detections carry ``FrameOutput.detection_scores``, not the class score ViP3D's own rules
            read, so each pipeline's thresholds are chosen on its own (on the train split).
        frame_heading: traditional-* only: the heading of each agent's (allocentric) predictor frame,
            "box" (its box's yaw) or "motion" (its track's direction of motion where it moved faster
            than 0.5 m/s: the frame its GT-trained predictor learned in, since a GT yaw follows the
            motion; ``vip3d.baselines.pipelines.track_inputs``).
        detections: traditional-* only: a dict (sample token -> the detector's boxes) shared by runs
            of the same checkpoint on the same dataset, so its single-frame detector runs once per
            frame across them (``vip3d.baselines.pipelines.TraditionalPipeline``); None: not kept.
        rule_overrides: ``model.track_rules.FIELD=VALUE`` items (`--set`) over the checkpoint's
            config: the inference-time track rules to run with instead of the trained ones
            (``snap_radius_m`` also ran in training, so switching it off measures the rule on a model
            trained with it). The results' meta records them as ``track_rules_set``.
    """

    checkpoint: Path
    data_dir: Path
    out: Path
    split: str = "val"
    method: str = "vip3d"
    predictor: Path | None = None
    device: str = "cpu"
    scenes: tuple[str, ...] | None = None
    progress: bool = True
    track_scores: tuple[float, float] | None = None
    frame_heading: str = "box"
    detections: dict | None = field(default=None, compare=False, repr=False)
    shard: tuple[int, int] | None = None
    rule_overrides: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_rule_overrides(self.rule_overrides)
        if self.method not in METHODS:
            raise UserError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        if self.track_scores is not None:
            if not self.method.startswith("traditional-"):
                raise UserError(f"--track-scores sets the traditional pipelines' tracker, not method {self.method!r}")
            birth, low = self.track_scores
            if not 0 <= low <= birth <= 1:
                raise UserError(f"--track-scores BIRTH MIN needs 0 <= MIN <= BIRTH <= 1, got {birth} {low}")
        if self.frame_heading not in FRAME_HEADINGS:
            raise UserError(f"--frame-heading must be box or motion, got {self.frame_heading!r}")
        if self.frame_heading != "box" and not self.method.startswith("traditional-"):
            raise UserError(f"--frame-heading {self.frame_heading} sets the traditional pipelines' predictor frame "
                            f"(their predictors learned on GT, whose yaw follows the motion), not method {self.method!r}")
        if self.shard is not None and not (self.shard[1] >= 1 and 0 <= self.shard[0] < self.shard[1]):
            raise UserError(f"--shard I/N needs 0 <= I < N, got {self.shard[0]}/{self.shard[1]}")
        if self.method in NEEDS_PREDICTOR and self.predictor is None:
            raise UserError(f"method {self.method!r} needs --predictor (a trajectory-predictor checkpoint)")


def check_rule_overrides(items) -> None:
    """UserError unless every `--set` item of ``items`` is KEY=VALUE with KEY under RULES_PREFIX."""
    for item in items:
        key = item.partition("=")[0].strip()
        if not key.startswith(RULES_PREFIX) or key == RULES_PREFIX:
            raise UserError(f"--set {item!r}: only model.track_rules.* can change at inference (the rest is "
                            f"the trained model's); e.g. --set model.track_rules.birth_score=0.5")
    parse_set(list(items))  # KEY=VALUE or one line saying how


def load_model(run: PredictRun):
    """The checkpoint's model and config, with ``run.rule_overrides`` applied to both."""
    from vip3d.checkpoint import load_checkpoint  # torch at import: keeps `vip3d predict --help` fast

    model, cfg = load_checkpoint(run.checkpoint, run.device)
    if cfg.train.stage is Stage.PERCEPTION and run.method in ("vip3d", "trajectories", "trajectories+queries"):
        raise UserError(f"{run.checkpoint}: a perception-stage detector has no trained tracker or trajectory "
                        f"head, so method {run.method!r} means nothing; use --method detections or a traditional "
                        f"pipeline, or fine-tune it first (vip3d train --init {run.checkpoint})")
    if run.rule_overrides:
        cfg = apply_set(cfg, list(run.rule_overrides))  # a bad value: one line naming the key
        model.cfg = cfg.model  # the track rules read model.cfg.track_rules at every frame
    return model, cfg


class Pipeline(Protocol):
    """What predict runs: ``reset`` at each scene start, ``step`` on each frame (B = 1)."""

    def reset(self) -> None: ...

    def step(self, frame, T_global_ego: np.ndarray) -> SamplePredictions: ...


class ViP3DPipeline:
    """ViP3D end to end: state only in the track queries (vip3d.inference.StreamingInference)."""

    def __init__(self, model, cfg):
        from vip3d.inference import StreamingInference  # torch at import: keeps `vip3d predict --help` fast
        self.stream = StreamingInference(model, cfg)

    def reset(self) -> None:
        """New scene: forget the tracks."""
        self.stream.reset()

    def step(self, frame, T_global_ego: np.ndarray) -> SamplePredictions:
        """Detect, track and predict one frame."""
        return frame_prediction_to_global(self.stream.step(frame), T_global_ego)


class DetectionPipeline:
    """The detector alone: each frame from an empty track state, no ids carried between frames."""

    def __init__(self, model, min_score: float = DETECTION_MIN_SCORE):
        self.model, self.min_score = model.eval(), min_score

    def reset(self) -> None:
        """Nothing is remembered between frames."""

    def detect(self, frame, trajectories: bool = True):
        """The queries of this frame (B = 1) scoring at least ``min_score`` that HeadConfig.nms_radius_m
        keeps, as a FramePrediction in the ego frame (track ids are query indices; without
        ``trajectories`` the decoder does not run and they are empty)."""
        import torch  # these three load torch: here, `vip3d predict --help` stays fast

        from vip3d.inference import FramePrediction  # (torch)
        from vip3d.model.boxes import circle_nms, decode_boxes  # (torch)

        frame = frame.to(next(self.model.parameters()).device)
        out = self.model.forward_frame(frame, self.model.tracker.initial_state(1, frame.images.device),
                                       predict=trajectories)
        scores, labels = out.detection_scores[0], out.logits[-1][0].argmax(-1)
        keep = (scores >= self.min_score) & out.valid[0]
        keep &= circle_nms(out.codes[-1][0, :, :2], torch.where(keep, scores, -1.0), labels,
                           self.model.cfg.head.nms_radius_m)
        sel = torch.nonzero(keep).squeeze(1)
        if trajectories:
            traj, mode_logits = self.model.trajectories(out, torch.zeros_like(sel), sel)
            traj_scores = mode_logits.softmax(-1)
        else:
            traj = traj_scores = torch.zeros(len(sel), 0)
        return FramePrediction(
            boxes=decode_boxes(out.codes[-1][0, sel]), scores=scores[sel], labels=labels[sel], track_ids=sel,
            trajectories=traj, traj_scores=traj_scores, query_features=out.query[0, sel])

    def step(self, frame, T_global_ego: np.ndarray) -> SamplePredictions:
        """``detect`` with trajectories, in the global frame."""
        return frame_prediction_to_global(self.detect(frame), T_global_ego)


def build_pipeline(run: PredictRun, model, cfg, reader) -> Pipeline:
    """The pipeline ``run.method`` names, around the loaded ViP3D checkpoint."""
    if run.method == "vip3d":
        return ViP3DPipeline(model, cfg)
    if run.method == "detections":
        return DetectionPipeline(model)
    from vip3d.baselines.pipelines import (
        build_baseline_pipeline,  # torch at import: keeps `vip3d predict --help` fast
    )
    return build_baseline_pipeline(run.method, model, cfg, run.predictor, run.device, reader, run.track_scores,
                                   run.frame_heading, run.detections, run.checkpoint)


def predict(run: PredictRun) -> dict:
    """Run ``run.method`` over the split and write ``run.out``; returns a small summary."""
    import torch  # these two load torch: here, `vip3d predict --help` stays fast

    from vip3d.data.dataset import scene_frames  # (torch)

    t_start = time.perf_counter()
    check_output_file(run.out)  # before the run, not after it
    model, cfg = load_model(run)
    reader = NuScenesReader(run.data_dir)
    scenes = list(run.scenes) if run.scenes is not None else nonempty_split(reader, run.split, "predict")
    if run.shard is not None:
        scenes = scenes[run.shard[0]::run.shard[1]]
    pipeline = build_pipeline(run, model, cfg, reader)
    total = sum(len(reader.scene(n).sample_tokens) for n in scenes)
    samples: dict[str, SamplePredictions] = {}
    bar = None
    if run.progress:
        bar = tqdm(total=total, desc=f"predict {run.method}", unit="frame")
    t_model = 0.0
    with torch.no_grad():
        for frame in scene_frames(reader, run.split, cfg.data, scenes=scenes, new_scene=pipeline.reset):
            token = frame.sample_token[0]
            t0 = time.perf_counter()
            samples[token] = pipeline.step(frame, reader.sample(token).T_global_ego)
            t_model += time.perf_counter() - t0
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    meta = {"checkpoint": str(run.checkpoint), "split": run.split, "method": run.method,
            "version": _version(), "predictor": None if run.predictor is None else str(run.predictor)}
    if run.frame_heading != "box":
        meta["frame_heading"] = run.frame_heading
    if run.rule_overrides:
        meta["track_rules_set"] = list(run.rule_overrides)
    if run.shard is not None:
        meta["shard"] = {"index": run.shard[0], "count": run.shard[1], "scenes": scenes}
    save_results(run.out, ResultsFile(meta, samples))
    elapsed = time.perf_counter() - t_start
    return {"samples": len(samples), "scenes": len(scenes), "seconds": elapsed,
            "seconds_per_frame": t_model / max(len(samples), 1), "out": str(run.out)}


def _version() -> str:
    try:
        return version("simscenes-vip3d")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        return "unknown"
