"""`vip3d probe --checkpoint RUN/checkpoint.pt --data DIR`: linear probes of cues and intents on the agent queries.

Runs the checkpoint over the fit and the eval split's scenes (``--source tracks``: ViP3D's streaming
inference; ``detections``: its detector alone, frame by frame), turns every box matched to a GT
agent into a ``vip3d.probe.ProbeSample``, fits and scores the probes (``vip3d.probe.probe_report``),
prints the table and writes the report JSON atomically.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from vip3d.config import Stage
from vip3d.data.ground_truth import GroundTruth
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import split_scene_names
from vip3d.errors import UserError
from vip3d.files import write_text_atomic
from vip3d.predict import DETECTION_MIN_SCORE, DetectionPipeline
from vip3d.probe import (BANDS, BOX_FEATURES, CLASS_NAMES, COUNTS, MATCH_THRESHOLD_M, MAX_RANGE_M, SOURCES,
                         FrameBoxes, format_table, frame_samples, probe_report, watch_traffic_rad)


@dataclass(frozen=True)
class ProbeRun:
    """One `vip3d probe` invocation.

    Attributes:
        checkpoint: ViP3D checkpoint. data_dir: SimScenes dataset root. out: JSON to write (None: none).
        source: one of SOURCES. split_fit / split_eval: the probes' fit and eval splits (disjoint scenes).
        max_scenes: at most this many scenes of each split (None: all). device: torch device.
        l2: the probes' L2 penalty. min_score: detections only: keep queries scoring at least this.
        progress: show a progress bar.
    """

    checkpoint: Path
    data_dir: Path
    out: Path | None = None
    source: str = "tracks"
    split_fit: str = "train"
    split_eval: str = "val"
    max_scenes: int | None = None
    device: str = "cpu"
    l2: float = 1e-2
    min_score: float = DETECTION_MIN_SCORE
    progress: bool = True

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise UserError(f"unknown --source {self.source!r}; choose one of {', '.join(SOURCES)}")
        if self.max_scenes is not None and self.max_scenes < 1:
            raise UserError(f"--max-scenes must be >= 1, got {self.max_scenes}")
        if self.l2 < 0:
            raise UserError(f"--l2 must be >= 0, got {self.l2}")


def detect(model, frame, min_score: float):
    """The detector alone on one frame (B = 1), as ``vip3d predict --method detections`` runs it,
    without trajectories (``DetectionPipeline.detect``)."""
    return DetectionPipeline(model, min_score).detect(frame, trajectories=False)


def collect_samples(run: ProbeRun, model, cfg, reader, gt, scenes: list[str], watch_rad: float, bar=None):
    """ProbeSamples of ``scenes`` (streamed in order, state reset per scene) and per-class match counts."""
    import torch  # these three import torch: here, `vip3d probe --help` stays fast

    from vip3d.data.dataset import scene_frames  # (torch)
    from vip3d.inference import StreamingInference  # (torch)

    stream = StreamingInference(model, cfg) if run.source == "tracks" else None
    samples, counts, current, history = [], {}, None, {}
    with torch.no_grad():
        for frame in scene_frames(reader, "all", cfg.data, scenes=scenes):
            info = reader.sample(frame.sample_token[0])
            if info.scene_name != current:
                current, history = info.scene_name, {}
                if stream is not None:
                    stream.reset()
            pred = stream.step(frame) if stream is not None else detect(model, frame, run.min_score)
            boxes = FrameBoxes.from_prediction(pred, tracked=stream is not None)
            samples += frame_samples(boxes, info.scene_name, info.index, info.T_global_ego, gt.agents(info.token),
                                     info.location, watch_rad, history, counts)
            if bar is not None:
                bar.update(1)
    return samples, {name: counts.get(name, dict.fromkeys(COUNTS, 0)) for name in CLASS_NAMES}


def run_probe(run: ProbeRun) -> dict:
    """Extract samples on both splits, fit and score every probe, write ``run.out``; returns the report."""
    from vip3d.checkpoint import load_checkpoint  # torch at import: keeps `vip3d probe --help` fast

    t_start = time.perf_counter()
    if not Path(run.checkpoint).is_file():
        raise UserError(f"{run.checkpoint}: checkpoint not found")
    reader = NuScenesReader(run.data_dir)
    scenes = probe_scenes(run, reader)
    watch_rad, watch_source = watch_traffic_rad(reader.meta_dir)
    model, cfg = load_checkpoint(run.checkpoint, run.device)
    if cfg.train.stage is Stage.PERCEPTION and run.source == "tracks":
        raise UserError(f"{run.checkpoint}: a perception-stage detector has no trained tracker, so its tracks mean "
                        f"nothing; use --source detections")
    gt = GroundTruth(reader, future_steps=1)
    bar = None
    if run.progress:
        total = sum(len(reader.scene(n).sample_tokens) for names in scenes.values() for n in names)
        bar = tqdm(total=total, desc=f"probe {run.source}", unit="frame")
    t0 = time.perf_counter()
    try:
        fit, fit_counts = collect_samples(run, model, cfg, reader, gt, scenes["fit"], watch_rad, bar)
        evaluate, eval_counts = collect_samples(run, model, cfg, reader, gt, scenes["eval"], watch_rad, bar)
    finally:
        if bar is not None:
            bar.close()
    t_extract = time.perf_counter() - t0
    t0 = time.perf_counter()
    tasks = probe_report(fit, evaluate, run.l2)
    t_fit = time.perf_counter() - t0
    meta = _meta(run, scenes, watch_rad, watch_source, fit + evaluate)
    meta["time_s"] = {"extract": t_extract, "fit": t_fit, "total": time.perf_counter() - t_start}
    report = {"meta": meta, "matching": {"fit": fit_counts, "eval": eval_counts}, "tasks": tasks}
    if run.out is not None:
        _write_json(Path(run.out), report)
    return report


def probe_scenes(run: ProbeRun, reader: NuScenesReader) -> dict[str, list[str]]:
    """{"fit": scene names, "eval": scene names} of the run's two splits (at most ``max_scenes`` each);
    UserError unless the dataset has cue tables and the splits are non-empty and disjoint."""
    if not reader.cues:
        raise UserError(f"{reader.meta_dir}: no cue tables, probes need a SimScenes dataset (simscenes_cues.json)")
    scenes = {}
    for role, split in (("fit", run.split_fit), ("eval", run.split_eval)):
        names = split_scene_names(reader, split)[:run.max_scenes]
        if not names:
            raise UserError(f"split {split!r} of {reader.root} has no scenes (--split-{role})")
        scenes[role] = names
    shared = set(scenes["fit"]) & set(scenes["eval"])
    if shared:
        raise UserError(f"--split-fit {run.split_fit} and --split-eval {run.split_eval} share scene "
                        f"{sorted(shared)[0]!r}; probes must be scored on scenes they were not fitted on")
    return scenes


def _meta(run: ProbeRun, scenes: dict, watch_rad: float, watch_source: str, samples: list) -> dict:
    """What the report's probes were fitted and scored on (its ``meta``, but for the timings)."""
    return {"checkpoint": str(run.checkpoint), "data": str(run.data_dir), "source": run.source,
            "split_fit": run.split_fit, "split_eval": run.split_eval,
            "scenes_fit": scenes["fit"], "scenes_eval": scenes["eval"],
            "match_threshold_m": MATCH_THRESHOLD_M, "max_range_m": MAX_RANGE_M,
            "bands_m": {name: [lo, hi] for name, lo, hi in BANDS},
            "watch_traffic_rad": watch_rad, "watch_traffic_source": watch_source,
            "head_ahead_below_rad": 0.5 * watch_rad, "l2": run.l2,
            "min_score": run.min_score if run.source == "detections" else None,
            "feature_dims": {"queries": next((int(s.queries.shape[0]) for s in samples), None),
                             "box": BOX_FEATURES}}


def _write_json(path: Path, obj: dict) -> None:
    """Atomically: a crash leaves the old file or none, never half of one."""
    write_text_atomic(path, json.dumps(obj, indent=1))


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of `vip3d probe`."""
    p.add_argument("--checkpoint", required=True, type=Path, help="ViP3D checkpoint (RUN/checkpoint.pt)")
    p.add_argument("--data", required=True, type=Path, help="SimScenes dataset root (needs simscenes_cues.json)")
    p.add_argument("--out", type=Path, default=Path("probe.json"), help="report JSON to write (default: probe.json)")
    p.add_argument("--source", choices=SOURCES, default="tracks",
                   help="whose queries: ViP3D's reported tracks (default), or the detector alone frame by frame "
                        "(perception-only checkpoints)")
    p.add_argument("--split-fit", default="train", help="split the probes are fitted on (default: train)")
    p.add_argument("--split-eval", default="val", help="split they are scored on (default: val)")
    p.add_argument("--max-scenes", type=int, default=None, help="at most this many scenes of each split")
    p.add_argument("--l2", type=float, default=1e-2,
                   help="L2 penalty of the probes on standardised features (default 0.01)")
    p.add_argument("--min-score", type=float, default=DETECTION_MIN_SCORE,
                   help=f"--source detections: keep queries scoring at least this (default {DETECTION_MIN_SCORE})")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Extract, fit, print the table and write the JSON."""
    import torch  # here, not at the top: keeps `vip3d probe --help` fast

    torch.set_num_threads(max(1, args.threads))
    report = run_probe(ProbeRun(checkpoint=args.checkpoint, data_dir=args.data, out=args.out, source=args.source,
                                split_fit=args.split_fit, split_eval=args.split_eval, max_scenes=args.max_scenes,
                                device=args.device, l2=args.l2, min_score=args.min_score,
                                progress=not args.no_progress))
    m = report["meta"]
    counts = "; ".join(f"{role}: " + ", ".join(f"{c} {v['samples']} of {v['gt']} GT" for c, v in per.items())
                       for role, per in report["matching"].items())
    print(f"probes on {m['source']} queries: fit {m['split_fit']} ({len(m['scenes_fit'])} scenes), eval "
          f"{m['split_eval']} ({len(m['scenes_eval'])} scenes); matched samples within {m['max_range_m']:g} m: "
          f"{counts}")
    print("balanced accuracy (mean per-class recall) of a linear probe on the agent queries and on the box track:")
    print(format_table(report["tasks"]))
    print(f"wrote {args.out} in {m['time_s']['total']:.1f} s")
    return 0
