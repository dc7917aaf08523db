"""`vip3d eval`: EPA, minADE/minFDE/MR, AMOTA/AMOTP/IDS and mAP of a results file against a dataset.

Everything is compared in the global frame. Per sample (keyframe), like nuScenes' loaders:
  - GT: vehicles and pedestrians (``vip3d.data.GroundTruth``) within the class range of the ego
    (vehicle 50 m, pedestrian 40 m, the devkit's detection/tracking ranges), without boxes that have
    no lidar or radar point (when the records carry those counts);
  - predictions: the results file's boxes of the sample, same range filter.
Then per class (vehicle, pedestrian):
  - detection: AP at 0.5/1/2/4 m and the true-positive errors ATE / ASE / AOE / AVE at 2 m
    (``vip3d.metrics.detection``), all samples of the split;
  - tracking: AMOTA/AMOTP/IDS (``vip3d.metrics.tracking``), scene by scene, after averaging each
    track's score and interpolating tracks over skipped keyframes, all samples;
  - prediction: EPA and minADE/minFDE/MR on matched agents (``vip3d.metrics.epa``), only on samples
    with a full horizon of future keyframes in their scene (the paper: "every step except for steps
    that do not have enough future frames"); predictions with a score below ``min_pred_score`` are
    dropped first (mAP and AMOTA sweep the score themselves and see every box).
The "mean" column averages the classes that have GT (counts such as IDS are summed).

``subset`` (SimScenes datasets) scores prediction only on some GT agents; matching still sees every
agent (see ``vip3d.metrics.epa``): "ambiguous", those whose cue record says their intent was not yet
readable from motion at that keyframe; "cued", those of them that show a cue of it then (a turn
signal, a pedestrian's head yaw: ``GTAgent.cued``), the agents a model that reads cues can do better on.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vip3d.data.ground_truth import GroundTruth
from vip3d.data.splits import nonempty_split
from vip3d.errors import UserError
from vip3d.metrics.detection import (TP_ERRORS, BoxAttributes, DetectionSample, mean_average_precision,
                                     quaternion_yaws, true_positive_errors)
from vip3d.metrics.epa import EPAConfig, EPACounts, FrameMatch, mean_over_types
from vip3d.metrics.results_file import CLASS_NAMES, ResultsFile, load_results, merge_results
from vip3d.metrics.tracking import (TrackingFrame, average_track_scores, interpolate_tracks,
                                    on_agent_by_track_age, tracking_metrics)

SUBSETS = ("all", "ambiguous", "cued")
#: the range bands [m] from the ego of the EPA decomposition (``by_range``; the last ends at the class range)
RANGE_EDGES_M = (0.0, 20.0, 30.0, np.inf)
#: raised whenever ``evaluate`` adds or changes a metric (1: by_motion); `vip3d experiments` scores an
#: eval cell written by an older version again from its results file, without predicting again
METRICS_VERSION = 1
#: the bands [m] of how far a GT agent moves over the horizon (``by_motion``: where the trajectories miss)
MOTION_EDGES_M = (0.0, 1.0, 4.0, 10.0, np.inf)


@dataclass(frozen=True)
class EvalConfig:
    """What is evaluated and how.

    Attributes:
        future_steps: T, future keyframes scored (12 = 6 s at 2 Hz); results need at least T steps.
        class_range_m: (class, max distance from the ego [m]) pairs, for GT and predictions.
        drop_gt_without_points: drop GT boxes with num_lidar_pts + num_radar_pts == 0 (devkit rule).
        min_pred_score: predictions below this detection score are left out of EPA/minADE/..
        epa: EPA thresholds and false-positive penalty.
        subset: GT agents prediction is scored on, one of SUBSETS: "all"; "ambiguous" (intent not
            readable from motion); "cued" (ambiguous, and a cue of the intent shows).
    """

    future_steps: int = 12
    class_range_m: tuple[tuple[str, float], ...] = (("vehicle", 50.0), ("pedestrian", 40.0))
    drop_gt_without_points: bool = True
    min_pred_score: float = 0.0
    epa: EPAConfig = field(default_factory=EPAConfig)
    subset: str = "all"

    def __post_init__(self) -> None:
        if self.subset not in SUBSETS:
            raise ValueError(f"EvalConfig.subset must be one of {', '.join(SUBSETS)}, got {self.subset!r}")
        if self.future_steps < 1:
            raise ValueError(f"EvalConfig.future_steps must be >= 1, got {self.future_steps}")
        if tuple(c for c, _ in self.class_range_m) != CLASS_NAMES:
            raise ValueError(f"EvalConfig.class_range_m must list {CLASS_NAMES} in order")


@dataclass
class _ClassData:
    """What one class collects while walking the samples."""

    detection: list = field(default_factory=list)  # DetectionSample per sample
    tracking: list = field(default_factory=list)  # per scene: list of TrackingFrame
    raw_tracks: list = field(default_factory=list)  # the same before score averaging / interpolation
    epa_by_range: list = field(default_factory=lambda: [EPACounts()] * (len(RANGE_EDGES_M) - 1))
    epa_by_motion: list = field(default_factory=lambda: [EPACounts()] * (len(MOTION_EDGES_M) - 1))

    @property
    def epa(self) -> EPACounts:
        """The class's EPA counts: its range bands' together."""
        return sum(self.epa_by_range, EPACounts())


def gt_arrays(gt, token: str, label: int, ego_xy: np.ndarray, max_range_m: float, cfg: EvalConfig):
    """(agents, xy (G, 2)) of one class at one sample after the range and point filters."""
    agents = []
    for a in gt.agents(token):
        if a.label != label or np.linalg.norm(a.translation[:2] - ego_xy) >= max_range_m:
            continue
        if cfg.drop_gt_without_points:
            rec = gt.reader.annotations_by_token.get(a.annotation_token, "evaluation")
            if "num_lidar_pts" in rec and rec.get("num_lidar_pts", 0) + rec.get("num_radar_pts", 0) == 0:
                continue
        agents.append(a)
    xy = np.array([a.translation[:2] for a in agents], dtype=np.float64).reshape(-1, 2)
    return agents, xy


def evaluate(results: ResultsFile, gt, split: str = "val", config: EvalConfig = EvalConfig(),
             progress: bool = False, scenes: list[str] | None = None) -> dict:
    """All metrics of ``results`` on ``split`` of the dataset behind ``gt`` (a vip3d.data.GroundTruth),
    or on its scenes named in ``scenes`` only (as `vip3d predict --scenes` ran)."""
    cfg, t_total = config, time.perf_counter()
    scenes, tokens = _scenes_scored(results, gt, split, cfg, scenes)
    timing = {"ground_truth_s": 0.0, "prediction_metrics_s": 0.0}
    data = {c: _ClassData() for c in CLASS_NAMES}
    num_pred_samples = 0
    for sc in tqdm(scenes, desc="eval", unit="scene") if progress else scenes:
        num_pred_samples += _add_scene(data, sc, results, gt, cfg, timing)
    per_class = _per_class(data, cfg, timing)
    mean = _mean(per_class, data)
    timing["total_s"] = time.perf_counter() - t_total
    return {
        "meta": {"metrics_version": METRICS_VERSION, "results_meta": results.meta, "split": split, "num_scenes": len(scenes),
                 "num_samples": len(tokens), "num_samples_prediction": num_pred_samples,
                 "subset": cfg.subset,
                 "config": {"future_steps": cfg.future_steps, "class_range_m": dict(cfg.class_range_m),
                            "drop_gt_without_points": cfg.drop_gt_without_points,
                            "min_pred_score": cfg.min_pred_score, "epa": asdict(cfg.epa)}},
        "per_class": per_class, "mean": mean, "time_s": timing,
    }


def _scenes_scored(results: ResultsFile, gt, split: str, cfg: EvalConfig,
                   names: list[str] | None = None) -> tuple[list, list[str]]:
    """The scenes of ``split`` (those of it in ``names`` where given) and their sample tokens;
    UserError unless ``results`` has exactly those samples."""
    if cfg.subset != "all" and not gt.has_cues:
        raise UserError(f"{gt.reader.meta_dir}: --subset {cfg.subset} needs simscenes_cues.json (a SimScenes dataset)")
    in_split = _split_scenes(gt, split)
    if names is not None:
        outside = [n for n in names if n not in in_split]
        if outside:
            raise UserError(f"scene {outside[0]!r} is not in split {split!r} of {gt.reader.root}")
        in_split = [n for n in in_split if n in names]
    scenes = [gt.reader.scene(n) for n in in_split]
    tokens = [t for sc in scenes for t in sc.sample_tokens]
    missing = [t for t in tokens if t not in results.samples]
    if missing:
        raise UserError(f"results lack {len(missing)} of the {len(tokens)} samples of split {split!r} "
                        f"(first: {missing[0]}); run `vip3d predict` on the same --data and --split")
    known = set(tokens)
    extra = [t for t in results.samples if t not in known]
    if extra:
        raise UserError(f"results have sample {extra[0]!r}, which is not in split {split!r} of {gt.reader.root}")
    return scenes, tokens


def _add_scene(data: dict, sc, results: ResultsFile, gt, cfg: EvalConfig, timing: dict) -> int:
    """Add one scene's samples to each class's detection, tracking and EPA data (``timing`` summed);
    returns how many of its samples have the full prediction horizon."""
    ranges = dict(cfg.class_range_m)
    frames = {c: [] for c in CLASS_NAMES}
    times = []
    n = len(sc.sample_tokens)
    num_pred_samples = 0
    for k, token in enumerate(sc.sample_tokens):
        t0 = time.perf_counter()
        info = gt.reader.sample(token)
        ego_xy = info.T_global_ego[:2, 3]
        times.append(info.timestamp_us)
        pred = results.samples[token]
        has_horizon = k + cfg.future_steps <= n - 1
        num_pred_samples += int(has_horizon)
        for label, name in enumerate(CLASS_NAMES):
            agents, gt_xy = gt_arrays(gt, token, label, ego_xy, ranges[name], cfg)
            keep = (pred.labels == label) & (np.linalg.norm(pred.translation[:, :2] - ego_xy, axis=1)
                                             < ranges[name])
            p = pred.select(keep)
            timing["ground_truth_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            data[name].detection.append(DetectionSample(p.translation[:, :2], p.scores, gt_xy,
                                                        _pred_attributes(p), _gt_attributes(agents)))
            frames[name].append(TrackingFrame.build([a.instance_token for a in agents], gt_xy,
                                                    p.tracking_ids, p.translation[:, :2], p.tracking_scores))
            if has_horizon:
                by_distance, by_moved = _epa_sample(p, agents, gt_xy, ego_xy, cfg, token)
                d = data[name]
                d.epa_by_range = [a + b for a, b in zip(d.epa_by_range, by_distance, strict=True)]
                d.epa_by_motion = [a + b for a, b in zip(d.epa_by_motion, by_moved, strict=True)]
            timing["prediction_metrics_s"] += time.perf_counter() - t0
            t0 = time.perf_counter()
    for name in CLASS_NAMES:
        data[name].raw_tracks.append(frames[name])
        data[name].tracking.append(interpolate_tracks(average_track_scores(frames[name]), times))
    return num_pred_samples


def _per_class(data: dict, cfg: EvalConfig, timing: dict) -> dict:
    """Each class's prediction (EPA, minADE, ...), tracking (AMOTA, ...) and detection (mAP, TP errors) metrics."""
    t0 = time.perf_counter()
    det = mean_average_precision({c: data[c].detection for c in CLASS_NAMES})
    tp_errors = {c: true_positive_errors(data[c].detection) for c in CLASS_NAMES}
    timing["detection_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    track = {c: tracking_metrics(data[c].tracking) for c in CLASS_NAMES}
    timing["tracking_s"] = time.perf_counter() - t0
    per_class = {}
    for c in CLASS_NAMES:
        e, tr = data[c].epa, track[c]
        per_class[c] = {
            "EPA": e.epa(cfg.epa.fp_penalty), "minADE": e.min_ade, "minADE_full": e.min_ade_full,
            "minFDE": e.min_fde, "MR": e.miss_rate,
            "AMOTA": tr.amota, "AMOTP": tr.amotp, "IDS": tr.ids, "MOTA": tr.mota, "MOTP": tr.motp,
            "recall": tr.recall, "mAP": det["AP"][c], "AP_by_threshold": det["AP_by_threshold"][c],
            **tp_errors[c],
            "counts": asdict(e),
            "by_range": by_range(data[c].epa_by_range, cfg.epa.fp_penalty, dict(cfg.class_range_m)[c]),
            "by_motion": by_motion(data[c].epa_by_motion),
            "on_agent_by_track_age": on_agent_by_track_age(data[c].raw_tracks, cfg.epa.match_threshold_m),
        }
    return per_class


def _mean(per_class: dict, data: dict) -> dict:
    """The metrics averaged over the classes (IDS summed; mAP and TP errors over the classes with GT)."""
    has_gt = [c for c in CLASS_NAMES if sum(len(s.gt_xy) for s in data[c].detection) > 0]
    mean = {m: mean_over_types({c: per_class[c][m] for c in CLASS_NAMES})
            for m in ("EPA", "minADE", "minADE_full", "minFDE", "MR", "AMOTA", "AMOTP", "MOTA", "MOTP", "recall")}
    mean["IDS"] = float(np.nansum([per_class[c]["IDS"] for c in CLASS_NAMES]))
    for m in ("mAP", *TP_ERRORS):
        mean[m] = float(np.mean([per_class[c][m] for c in has_gt])) if has_gt else float("nan")
    return mean


def _pred_attributes(p) -> BoxAttributes:
    """Sizes, yaws (from the rotations) and velocities of a sample's predictions."""
    return BoxAttributes(p.size_wlh, quaternion_yaws(p.rotation), p.velocity)


def _gt_attributes(agents) -> BoxAttributes:
    """The same of GT agents."""
    return BoxAttributes(np.array([a.size_wlh for a in agents], dtype=np.float64).reshape(-1, 3),
                         np.array([a.yaw for a in agents], dtype=np.float64),
                         np.array([a.velocity[:2] for a in agents], dtype=np.float64).reshape(-1, 2))


def _split_scenes(gt, split: str) -> list[str]:
    return nonempty_split(gt.reader, split, "evaluate")


def by_range(bands: list[EPACounts], fp_penalty: float, max_range_m: float) -> dict:
    """Per range band (``RANGE_EDGES_M``, and "0-30" for the first two together): EPA = match x hit -
    FP penalty (``EPACounts.decomposition``) with the band's GT agents (by their distance from the ego)
    and its unmatched predictions (by theirs), and the counts."""
    edges = [f"{e:g}" for e in RANGE_EDGES_M[:-1]] + [f"{max_range_m:g}"]
    named = {f"{lo}-{hi}": c for lo, hi, c in zip(edges[:-1], edges[1:], bands, strict=True)}
    named[f"0-{edges[2]}"] = bands[0] + bands[1]
    return {name: {"EPA": c.epa(fp_penalty), **c.decomposition(fp_penalty), "counts": asdict(c)}
            for name, c in named.items()}


def by_motion(bands: list[EPACounts]) -> dict:
    """Per band of how far the GT agent moves over the horizon (``MOTION_EDGES_M``: "0-1", "1-4",
    "4-10", "10+"): the match and hit of its GT agents with a full future, their minFDE and the counts
    (no false positives: an unmatched prediction has no GT motion)."""
    names = [f"{lo:g}-{hi:g}" for lo, hi in zip(MOTION_EDGES_M[:-2], MOTION_EDGES_M[1:-1])]
    names.append(f"{MOTION_EDGES_M[-2]:g}+")
    out = {}
    for name, c in zip(names, bands, strict=True):
        parts = c.decomposition()
        out[name] = {"match": parts["match"], "hit": parts["hit"], "minFDE": c.min_fde, "counts": asdict(c)}
    return out


def _epa_sample(p, agents, gt_xy, ego_xy, cfg: EvalConfig, token: str) -> tuple[list[EPACounts], list[EPACounts]]:
    """EPA counts of one class at one sample with a full horizon, per range band (they sum to the
    sample's counts) and per band of the GT agents' motion (``epa_frame_by_range`` and
    ``epa_frame_by_motion`` from one matching)."""
    t = cfg.future_steps
    keep = p.scores >= cfg.min_pred_score
    p = p.select(keep)
    if len(p) and p.trajectories.shape[2] < t:
        raise UserError(f"results, sample {token}: trajectories have {p.trajectories.shape[2]} steps, "
                        f"evaluation needs {t} (--future-steps)")
    trajs = p.trajectories[:, :, :t] if len(p) else np.zeros((0, 1, t, 2))
    fut = np.array([a.future_xy[:t] for a in agents], dtype=np.float64).reshape(-1, t, 2)
    valid = np.array([a.future_valid[:t] for a in agents], dtype=bool).reshape(-1, t)
    selected = None
    if cfg.subset != "all":
        selected = np.array([bool(getattr(a, cfg.subset)) for a in agents], dtype=bool)  # GTAgent.ambiguous | .cued
    frame = FrameMatch.build(p.translation[:, :2], trajs, gt_xy, fut, valid, cfg.epa)
    selected = frame.gt_mask(selected, "selected")
    return (frame.range_bands(ego_xy, RANGE_EDGES_M, cfg.epa, selected),
            frame.motion_bands(fut, MOTION_EDGES_M, cfg.epa, selected))


def evaluate_files(results_path: Path | str | list, data_dir: Path | str, split: str = "val",
                   config: EvalConfig = EvalConfig(), progress: bool = False) -> dict:
    """Load a results file (or the parts of one, ``merge_results``) and a dataset and evaluate
    (timings include loading)."""
    t0 = time.perf_counter()
    if isinstance(results_path, (list, tuple)):
        results = merge_results(results_path)
        results_path = results_path[0] if len(results_path) == 1 else [str(p) for p in results_path]
    else:
        results = load_results(results_path)
    t_results = time.perf_counter() - t0
    t0 = time.perf_counter()
    gt = GroundTruth(data_dir, future_steps=config.future_steps)
    t_reader = time.perf_counter() - t0
    out = evaluate(results, gt, split, config, progress)
    out["time_s"] = {"load_results_s": t_results, "load_dataset_s": t_reader, **out["time_s"]}
    out["time_s"]["total_s"] += t_results + t_reader
    out["meta"]["results_file"] = results_path if isinstance(results_path, list) else str(results_path)
    out["meta"]["data"] = str(data_dir)
    return out


#: the agents each prediction metric averages over: its count in EPACounts (shown beside the figure)
POPULATION = {"EPA": "num_gt", "minADE": "ade_count", "minADE_full": "fde_count", "minFDE": "fde_count",
              "MR": "fde_count"}
POPULATIONS_NOTE = ("Agents counted (n in brackets): EPA over the GT agents with a full future; minADE over every "
                    "matched GT agent with at least one annotated future step, as ViP3D's reference code; "
                    "minADE (full), minFDE and MR over the matched agents with a full future only.")
_ROWS = (("EPA", "EPA ↑", "{:.3f}"), ("minADE", "minADE [m] ↓", "{:.2f}"),
         ("minADE_full", "minADE (full) [m] ↓", "{:.2f}"), ("minFDE", "minFDE [m] ↓", "{:.2f}"),
         ("MR", "MR ↓", "{:.3f}"), ("AMOTA", "AMOTA ↑", "{:.3f}"), ("AMOTP", "AMOTP [m] ↓", "{:.3f}"),
         ("IDS", "IDS ↓", "{:.0f}"), ("mAP", "mAP ↑", "{:.3f}"), ("ATE", "ATE [m] ↓", "{:.3f}"),
         ("ASE", "ASE ↓", "{:.3f}"), ("AOE", "AOE [rad] ↓", "{:.3f}"), ("AVE", "AVE [m/s] ↓", "{:.3f}"))


def _fmt(v, pattern: str) -> str:
    return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else pattern.format(v)


def _population(per_class: dict, key: str) -> str:
    """" (n)": how many agents a prediction metric averages over ("" for the others)."""
    counts = per_class.get("counts", {})
    return f" ({counts[POPULATION[key]]})" if key in POPULATION and POPULATION[key] in counts else ""


def format_markdown(metrics: dict) -> str:
    """A readable Markdown table of ``evaluate``'s output (metrics as rows, classes as columns)."""
    m = metrics["meta"]
    lines = [f"Split `{m['split']}`: {m['num_scenes']} scenes, {m['num_samples']} samples "
             f"({m['num_samples_prediction']} with a full {m['config']['future_steps']}-step horizon); "
             f"prediction agents: {m['subset']}.", "",
             "| metric | " + " | ".join(CLASS_NAMES) + " | mean |", "|---|" + "---:|" * (len(CLASS_NAMES) + 1)]
    for key, title, pattern in _ROWS:
        if key not in metrics["mean"]:  # a metrics file written before the metric existed
            continue
        cells = [_fmt(metrics["per_class"][c][key], pattern) + _population(metrics["per_class"][c], key)
                 for c in CLASS_NAMES]
        lines.append(f"| {title} | " + " | ".join(cells) + f" | {_fmt(metrics['mean'][key], pattern)} |")
    counts = {c: metrics["per_class"][c]["counts"] for c in CLASS_NAMES}
    lines += ["", POPULATIONS_NOTE, "EPA counts: " + "; ".join(
        f"{c}: N_GT {counts[c]['num_gt']}, hits {counts[c]['num_hit']}, FP {counts[c]['num_fp']}, "
        f"predicted {counts[c]['num_pred']}" for c in CLASS_NAMES)]
    if all("by_range" in metrics["per_class"][c] for c in CLASS_NAMES):
        lines.append("EPA by range from the ego [m] (EPA = match x hit - FP penalty; N_GT): " + "; ".join(
            f"{c}: " + ", ".join(f"{band} {_fmt(v['EPA'], '{:.3f}')} = {_fmt(v['match'], '{:.2f}')} x "
                                 f"{_fmt(v['hit'], '{:.2f}')} - {_fmt(v['FP penalty'], '{:.2f}')} "
                                 f"({v['counts']['num_gt']})"
                                 for band, v in metrics["per_class"][c]["by_range"].items())
            for c in CLASS_NAMES))
    if all("by_motion" in metrics["per_class"][c] for c in CLASS_NAMES):
        lines.append("Hit by how far the GT agent moves over the horizon [m] (match, hit; N_GT): " + "; ".join(
            f"{c}: " + ", ".join(f"{band} {_fmt(v['match'], '{:.2f}')}, {_fmt(v['hit'], '{:.2f}')} "
                                 f"({v['counts']['num_gt']})"
                                 for band, v in metrics["per_class"][c]["by_motion"].items())
            for c in CLASS_NAMES))
    ages = {c: metrics["per_class"][c].get("on_agent_by_track_age") for c in CLASS_NAMES}
    if all(ages.values()):
        within = m["config"]["epa"]["match_threshold_m"]
        lines.append(f"Boxes within {within:g} m of an agent, by track age [keyframes] (boxes): " + "; ".join(
            f"{c}: " + ", ".join(f"{a} {_fmt(v['on_agent'], '{:.2f}')} ({v['boxes']})" for a, v in ages[c].items())
            for c in CLASS_NAMES))
    t = metrics["time_s"]
    lines.append("Evaluation time: " + ", ".join(f"{k[:-2].replace('_', ' ')} {v:.2f} s" for k, v in t.items()))
    return "\n".join(lines) + "\n"
