"""The results JSON of `vip3d predict` (docs/CONTRACTS.md): typed arrays in, validated, written atomically.

Format: the nuScenes detection/tracking submission plus trajectories, all in the global frame:

    {"meta": {"checkpoint": ..., "split": "val", "method": "vip3d", "version": ...},
     "results": {"<sample_token>": [{"sample_token", "translation": [x, y, z], "size": [w, l, h],
        "rotation": [w, x, y, z], "velocity": [vx, vy], "detection_name": "car|pedestrian",
        "detection_score", "attribute_name", "tracking_id": "7", "tracking_name", "tracking_score",
        "trajectories": [[[x, y] x T] x K] (absolute positions), "trajectory_scores": [K]}, ...]}}

Every record passes the devkit's ``DetectionBox.deserialize`` and ``TrackingBox.deserialize``.
ViP3D predicts two classes; a vehicle is written as nuScenes' ``car`` and reads back, like every
other nuScenes vehicle name, as ``vehicle`` (``CLASS_OF_NAME``); ``attribute_name`` comes from the
box's speed, as nuScenes baselines without an attribute head do (``attribute_of``). ``vehicle`` and
``pedestrian`` as names (results files before the nuScenes names) still read; ``traffic_cone`` and
``barrier`` boxes are no ViP3D class and are skipped.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.errors import UserError
from vip3d.files import write_json_atomic

CLASS_NAMES: tuple[str, ...] = ("vehicle", "pedestrian")
#: the nuScenes detection name each class is written as
NUSCENES_NAME: tuple[str, ...] = ("car", "pedestrian")
#: nuScenes detection names (and the project's own two) -> class index; vehicle = vehicle.*, as the GT
CLASS_OF_NAME: dict[str, int] = {
    **{n: 0 for n in ("car", "truck", "bus", "trailer", "construction_vehicle", "motorcycle", "bicycle", "vehicle")},
    "pedestrian": 1}
#: nuScenes detection names that are no ViP3D class: such boxes are skipped on reading
IGNORED_NAMES: tuple[str, ...] = ("traffic_cone", "barrier")
MOVING_MPS = 0.2  # a box faster than this is "moving" (attribute_name)


def attribute_of(label: int, velocity_xy) -> str:
    """nuScenes attribute of a predicted box from its speed: vehicle.moving / vehicle.stopped,
    pedestrian.moving / pedestrian.standing."""
    moving = float(np.hypot(*velocity_xy[:2])) > MOVING_MPS
    if CLASS_NAMES[label] == "vehicle":
        return "vehicle.moving" if moving else "vehicle.stopped"
    return "pedestrian.moving" if moving else "pedestrian.standing"


@dataclass(frozen=True)
class SamplePredictions:
    """Predicted agents of one sample, global frame; every array is over the N agents.

    Attributes:
        translation: (N, 3) box centres [m]. size_wlh: (N, 3) [m]. rotation: (N, 4) (w, x, y, z).
        velocity: (N, 2) [m/s]. labels: (N,) int (0 vehicle, 1 pedestrian). scores: (N,) detection.
        tracking_ids: (N,) str. tracking_scores: (N,).
        trajectories: (N, K, T, 2) absolute future positions [m]. trajectory_scores: (N, K).
    """

    translation: np.ndarray
    size_wlh: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    labels: np.ndarray
    scores: np.ndarray
    tracking_ids: np.ndarray
    tracking_scores: np.ndarray
    trajectories: np.ndarray
    trajectory_scores: np.ndarray

    def __len__(self) -> int:
        return len(self.labels)

    @staticmethod
    def empty() -> SamplePredictions:
        """No agent."""
        z = np.zeros
        return SamplePredictions(z((0, 3)), z((0, 3)), z((0, 4)), z((0, 2)), z(0, np.int64), z(0),
                                 np.zeros(0, dtype=object), z(0), z((0, 0, 0, 2)), z((0, 0)))

    def select(self, mask: np.ndarray) -> SamplePredictions:
        """The agents where ``mask`` (N,) is True."""
        return SamplePredictions(*(getattr(self, f)[mask] for f in self.__dataclass_fields__))


@dataclass(frozen=True)
class ResultsFile:
    """A whole results file: ``meta`` and the predictions of every sample token."""

    meta: dict
    samples: dict[str, SamplePredictions]


def _vector(rec: dict, key: str, n: int, where: str) -> list[float]:
    v = rec.get(key)
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise UserError(f"{where}: field '{key}' must be a list of {n} numbers, got {v!r:.60}")
    try:
        out = [float(x) for x in v]
    except (TypeError, ValueError):
        raise UserError(f"{where}: field '{key}' must hold numbers, got {v!r:.60}") from None
    if not all(math.isfinite(x) for x in out):
        raise UserError(f"{where}: field '{key}' has a non-finite value")
    return out


def _number(rec: dict, key: str, where: str) -> float:
    v = rec.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UserError(f"{where}: field '{key}' must be a finite number, got {v!r:.60}")
    return float(v)


def _parse_sample(token: str, records: list, path: Path) -> SamplePredictions:
    if not isinstance(records, list):
        raise UserError(f"{path}: results[{token!r}] must be a list of boxes")
    if not records:
        return SamplePredictions.empty()
    cols: dict[str, list] = {k: [] for k in SamplePredictions.__dataclass_fields__}
    shape = None
    for i, rec in enumerate(records):
        where = f"{path}: sample {token}, box {i}"
        if not isinstance(rec, dict):
            raise UserError(f"{where}: must be an object")
        if rec.get("sample_token", token) != token:
            raise UserError(f"{where}: field 'sample_token' is {rec.get('sample_token')!r}, listed under {token!r}")
        name = rec.get("detection_name")
        if name in IGNORED_NAMES:
            continue
        if name not in CLASS_OF_NAME:
            raise UserError(f"{where}: field 'detection_name' must be a nuScenes detection name "
                            f"({', '.join(CLASS_OF_NAME)}; or {', '.join(IGNORED_NAMES)}, skipped), got {name!r:.60}")
        if "tracking_id" not in rec:
            raise UserError(f"{where}: field 'tracking_id' is missing")
        try:
            trajs = np.asarray(rec.get("trajectories"), dtype=np.float64)
        except (TypeError, ValueError):
            raise UserError(f"{where}: field 'trajectories' must be a K x T x 2 list of numbers") from None
        if trajs.ndim != 3 or trajs.shape[2] != 2 or not np.isfinite(trajs).all():
            raise UserError(f"{where}: field 'trajectories' must be K x T x 2 finite numbers, got shape {trajs.shape}")
        if shape is not None and trajs.shape != shape:
            raise UserError(f"{where}: field 'trajectories' has shape {trajs.shape}, box 0 has {shape}")
        shape = trajs.shape
        cols["translation"].append(_vector(rec, "translation", 3, where))
        cols["size_wlh"].append(_vector(rec, "size", 3, where))
        cols["rotation"].append(_vector(rec, "rotation", 4, where))
        cols["velocity"].append(_vector(rec, "velocity", 2, where))
        cols["labels"].append(CLASS_OF_NAME[name])
        cols["scores"].append(_number(rec, "detection_score", where))
        cols["tracking_ids"].append(str(rec["tracking_id"]))
        cols["tracking_scores"].append(_number(rec, "tracking_score", where) if "tracking_score" in rec
                                       else cols["scores"][-1])
        cols["trajectories"].append(trajs)
        cols["trajectory_scores"].append(_vector(rec, "trajectory_scores", shape[0], where))
    if not cols["labels"]:
        return SamplePredictions.empty()
    ids = np.empty(len(cols["labels"]), dtype=object)
    ids[:] = cols["tracking_ids"]
    return SamplePredictions(
        np.array(cols["translation"]), np.array(cols["size_wlh"]), np.array(cols["rotation"]),
        np.array(cols["velocity"]), np.array(cols["labels"], dtype=np.int64), np.array(cols["scores"]),
        ids, np.array(cols["tracking_scores"]), np.stack(cols["trajectories"]),
        np.array(cols["trajectory_scores"]))


def load_results(path: Path | str) -> ResultsFile:
    """Read and validate a results file; a malformed one raises UserError naming sample and field."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"results file {path} does not exist (write one with `vip3d predict`)")
    try:
        data = json.loads(path.read_bytes())
    except json.JSONDecodeError as err:
        raise UserError(f"{path}: not valid JSON ({err.msg} at line {err.lineno})") from None
    except UnicodeDecodeError as err:  # random bytes: not UTF-8 / 16 / 32 text at all
        raise UserError(f"{path}: not a JSON text file (byte {err.start} is not {err.encoding}); "
                        "write one with `vip3d predict`") from None
    if not isinstance(data, dict) or not isinstance(data.get("results"), dict):
        raise UserError(f"{path}: expected an object with a 'results' object of sample_token -> boxes")
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        raise UserError(f"{path}: 'meta' must be an object")
    return ResultsFile(meta, {tok: _parse_sample(tok, recs, path) for tok, recs in data["results"].items()})


def merge_results(paths: list[Path | str]) -> ResultsFile:
    """One results file from the parts that `vip3d predict --shard I/N` wrote: the same run (meta
    alike but for the shard), every shard of N once, no sample twice; UserError naming the parts else."""
    paths = [Path(p) for p in paths]
    parts = [load_results(p) for p in paths]
    if len(parts) == 1 and "shard" not in parts[0].meta:
        return parts[0]
    def run_of(meta: dict) -> dict:
        return {k: v for k, v in meta.items() if k != "shard"}
    seen: dict[int, Path] = {}
    for path, part in zip(paths, parts):
        shard = part.meta.get("shard")
        if not isinstance(shard, dict):
            raise UserError(f"{path} is a whole results file, not a part of `vip3d predict --shard I/N`")
        if run_of(part.meta) != run_of(parts[0].meta):
            diff = sorted(k for k in set(run_of(part.meta)) | set(run_of(parts[0].meta))
                          if part.meta.get(k) != parts[0].meta.get(k))
            raise UserError(f"{path} and {paths[0]} are parts of different runs (differ in: {', '.join(diff)})")
        if shard["count"] != parts[0].meta["shard"]["count"]:
            raise UserError(f"{path} is a shard of {shard['count']}, {paths[0]} of {parts[0].meta['shard']['count']}")
        if shard["index"] in seen:
            raise UserError(f"{path} and {seen[shard['index']]} are both shard {shard['index']}/{shard['count']} "
                            "(overlapping parts)")
        seen[shard["index"]] = path
    count = parts[0].meta["shard"]["count"]
    missing = [f"{i}/{count}" for i in range(count) if i not in seen]
    if missing:
        raise UserError(f"results shard(s) {', '.join(missing)} missing; give every part")
    samples: dict[str, SamplePredictions] = {}
    owner: dict[str, Path] = {}
    for path, part in zip(paths, parts):
        for token, pred in part.samples.items():
            if token in samples:
                raise UserError(f"sample {token} is in both {owner[token]} and {path} (overlapping parts)")
            samples[token], owner[token] = pred, path
    return ResultsFile(run_of(parts[0].meta), samples)


def sample_records(token: str, p: SamplePredictions) -> list[dict]:
    """The JSON records of one sample's predictions."""
    out = []
    for i in range(len(p)):
        label = int(p.labels[i])
        name = NUSCENES_NAME[label]
        out.append({
            "sample_token": token, "translation": [float(x) for x in p.translation[i]],
            "size": [float(x) for x in p.size_wlh[i]], "rotation": [float(x) for x in p.rotation[i]],
            "velocity": [float(x) for x in p.velocity[i]], "detection_name": name,
            "detection_score": float(p.scores[i]), "attribute_name": attribute_of(label, p.velocity[i]),
            "tracking_id": str(p.tracking_ids[i]),
            "tracking_name": name, "tracking_score": float(p.tracking_scores[i]),
            "trajectories": np.round(p.trajectories[i].astype(np.float64), 4).tolist(),
            "trajectory_scores": [float(x) for x in p.trajectory_scores[i]],
        })
    return out


def save_results(path: Path | str, results: ResultsFile) -> None:
    """Write a results file atomically."""
    write_json_atomic(path, {"meta": results.meta,
                             "results": {tok: sample_records(tok, p) for tok, p in results.samples.items()}})
