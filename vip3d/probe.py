"""`vip3d probe`: do the agent queries carry the visual cues? Linear probes on matched tracks.

For every reported box of a frame matched to a GT agent of its class (Hungarian on the centre
distance in the global frame, at most ``MATCH_THRESHOLD_M``: ``vip3d.metrics.epa.match_agents``),
one ``ProbeSample`` holds two feature vectors and the agent's labels:

    queries  the box's agent query (``FramePrediction.query_features``)
    box      what a box tracker knows: the same track's centres at the last HISTORY keyframes,
             relative to the current centre, in the current ego frame rotated into the box's
             heading frame (x along the box), each with a validity flag (missing: zeros, flag 0),
             then sin / cos of the box yaw (ego frame), its size (w, l, h) and speed (BOX_FEATURES)

Tasks (``TASKS``), each a set of classes on the agents it applies to:
    cue now (every sample with a cue record): indicator (vehicles: none / left / right / both lit
        now), brake (vehicles: off / on), head (pedestrians: ahead / left / right);
    intent (only where the cue record says the intent is ambiguous from motion): the groups of
        ``simscenes/stats.py``: junction vehicles left / straight / right, vehicles of an arterial
        town lane_change_left / straight / lane_change_right, pedestrians cross / wait.

Each task is probed per range band of the agent's distance to the ego (``BANDS``: the first three
partition "all", 0-50 m, farther agents are left out; "0-30" is the issue's "within 30 m") by a multinomial logistic regression fitted on the fit split's samples
and scored by balanced accuracy (mean per-class recall over the classes present) on the eval split's.

Sources: "tracks" runs ``vip3d.inference.StreamingInference`` (the track id keys the box history);
"detections" runs the detector alone, frame by frame from an empty track state (as ``vip3d predict
--method detections``; for perception-only checkpoints), where a box's history is the previous
frames' detections matched to the same GT instance. The run itself (model, dataset, the frame loop)
is ``vip3d.commands.probe``; everything here is a pure function of arrays and records.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.data.cues import CUE_ATTRIBUTES, HEAD_TURNED_RAD, indicator_class
from vip3d.data.cues import head_class as cue_head_class
from vip3d.metrics.epa import match_agents
from vip3d.metrics.results_file import CLASS_NAMES  # vehicle, pedestrian: vip3d labels 0, 1

SOURCES = ("tracks", "detections")
MATCH_THRESHOLD_M = 2.0
HISTORY = 4  # past keyframes in the box features (2 s at 2 Hz)
BOX_FEATURES = 3 * HISTORY + 6  # (dx, dy, valid) per past keyframe, sin, cos, w, l, h, speed
BANDS = (("0-20", 0.0, 20.0), ("20-30", 20.0, 30.0), ("30-50", 30.0, 50.0), ("0-30", 0.0, 30.0), ("all", 0.0, 50.0))
MAX_RANGE_M = 50.0
#: SimScenes' turn of a waiting pedestrian's head towards traffic when the dataset does not say [rad]
#: (its default; the cue head's classes turn at half of it)
DEFAULT_WATCH_TRAFFIC_RAD = 2 * HEAD_TURNED_RAD


@dataclass(frozen=True)
class ProbeTask:
    """One probe target.

    Attributes:
        agent_label: vip3d class it applies to (0 vehicle, 1 pedestrian).
        classes: the label's classes, in index order.
        ambiguous_only: only samples whose cue record has ``ambiguous`` true (intent tasks).
    """

    agent_label: int
    classes: tuple[str, ...]
    ambiguous_only: bool = False


TASKS: dict[str, ProbeTask] = {
    "indicator": ProbeTask(0, CUE_ATTRIBUTES["indicator"]),
    "brake": ProbeTask(0, CUE_ATTRIBUTES["brake"]),
    "head": ProbeTask(1, CUE_ATTRIBUTES["head"]),
    "intent_vehicle_junction": ProbeTask(0, ("left", "straight", "right"), True),
    "intent_vehicle_lane_change": ProbeTask(0, ("lane_change_left", "straight", "lane_change_right"), True),
    "intent_pedestrian": ProbeTask(1, ("cross", "wait"), True),
}


# ----------------------------------------------------------------------------------------- labels

def watch_traffic_rad(meta_dir: Path) -> tuple[float, str]:
    """How far a waiting SimScenes pedestrian turns its head towards traffic [rad], and where from.

    Read from ``simscenes_generator.json`` (config.world.cues.wait_head_yaw_rad) when the dataset
    has it; otherwise DEFAULT_WATCH_TRAFFIC_RAD (1.3 rad) is assumed. The head probe calls a head
    "ahead" when it is turned less than half this angle from the body.
    """
    path = Path(meta_dir) / "simscenes_generator.json"
    try:
        value = json.loads(path.read_text())["config"]["world"]["cues"]["wait_head_yaw_rad"]
        return float(value), str(path)
    except (OSError, ValueError, KeyError, TypeError):
        return DEFAULT_WATCH_TRAFFIC_RAD, "assumed (no simscenes_generator.json config)"


def head_class(cue: dict, body_yaw: float, watch_rad: float) -> int | None:
    """ahead (0) / left (1) / right (2) of a pedestrian's head relative to its body yaw [rad, global]
    (``vip3d.data.cues.head_class``, turned from half ``watch_rad`` on); None when the record has no head yaw."""
    if cue.get("head_yaw") is None:
        return None
    return cue_head_class(float(cue["head_yaw"]), body_yaw, 0.5 * watch_rad)


def intent_task(category: str, intent: str, location: str) -> str | None:
    """The intent task an agent belongs to (``simscenes.stats.group_of``), None if none."""
    if category.startswith("human.pedestrian"):
        return "intent_pedestrian" if intent in ("cross", "wait") else None
    if not category.startswith("vehicle") or intent in ("parked", "static"):
        return None
    return "intent_vehicle_lane_change" if "arterial" in location else "intent_vehicle_junction"


def agent_labels(label: int, category: str, cue: dict | None, intent: str | None, body_yaw: float,
                 location: str, watch_rad: float) -> dict[str, int]:
    """task -> class index of one GT agent at one sample (the tasks that apply; {} without a cue)."""
    if cue is None:
        return {}
    out: dict[str, int] = {}
    if label == 0:
        out["indicator"] = indicator_class(cue)
        out["brake"] = int(bool(cue.get("brake")))
    elif label == 1:
        head = head_class(cue, body_yaw, watch_rad)
        if head is not None:
            out["head"] = head
    intent = intent if intent is not None else cue.get("intent")
    task = intent_task(category, intent or "", location)
    if task is not None and bool(cue.get("ambiguous")) and intent in TASKS[task].classes:
        out[task] = TASKS[task].classes.index(intent)
    return out


# --------------------------------------------------------------------------------------- features

def box_features(box: np.ndarray, past_xy: np.ndarray, past_valid: np.ndarray, T_global_ego: np.ndarray) -> np.ndarray:
    """(BOX_FEATURES,) box-only features of one track now (see the module docstring).

    Args:
        box: (9,) [x, y, z, w, l, h, yaw, vx, vy] now, ego frame [m, rad, m/s].
        past_xy: (HISTORY, 2) the track's global centres 1..HISTORY keyframes ago [m].
        past_valid: (HISTORY,) bool, whether the track had a box then.
        T_global_ego: (4, 4) ego -> global of the current frame.
    """
    r, t = T_global_ego[:2, :2], T_global_ego[:2, 3]
    past_ego = (np.asarray(past_xy, dtype=np.float64) - t) @ r  # global -> ego: R^T (p - t)
    rel = past_ego - box[:2]
    c, s = math.cos(box[6]), math.sin(box[6])
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    valid = np.asarray(past_valid, dtype=bool)
    hist = np.concatenate([np.where(valid[:, None], local, 0.0), valid[:, None].astype(np.float64)], axis=1)
    return np.concatenate([hist.ravel(), [s, c], box[3:6], [math.hypot(box[7], box[8])]]).astype(np.float32)


@dataclass(frozen=True)
class FrameBoxes:
    """The boxes one source reports for a frame (ego frame), with their agent queries.

    Attributes:
        boxes: (N, 9) [x, y, z, w, l, h, yaw, vx, vy]. labels: (N,) int vip3d class.
        queries: (N, C) float agent queries. track_ids: (N,) int, or None (detections: a box's
            history is that of the GT instance it matches).
    """

    boxes: np.ndarray
    labels: np.ndarray
    queries: np.ndarray
    track_ids: np.ndarray | None

    @staticmethod
    def from_prediction(pred, tracked: bool) -> FrameBoxes:
        """From a ``vip3d.inference.FramePrediction`` (torch)."""
        return FrameBoxes(pred.boxes.detach().cpu().double().numpy(), pred.labels.detach().cpu().numpy(),
                          pred.query_features.detach().cpu().float().numpy(),
                          pred.track_ids.detach().cpu().numpy() if tracked else None)


@dataclass(frozen=True)
class ProbeSample:
    """One matched GT agent at one sample: its features and labels.

    Attributes:
        scene, sample_token, instance_token: where. agent_label: vip3d class. distance_m: the GT
        agent's distance to the ego [m]. queries: (C,). box: (BOX_FEATURES,). labels: task -> class.
    """

    scene: str
    sample_token: str
    instance_token: str
    agent_label: int
    distance_m: float
    queries: np.ndarray
    box: np.ndarray
    labels: dict[str, int]


COUNTS = ("reported", "gt", "matched", "samples")


def frame_samples(frame: FrameBoxes, scene: str, frame_index: int, T_global_ego: np.ndarray, agents: list,
                  location: str, watch_rad: float, history: dict, counts: dict) -> list[ProbeSample]:
    """Match one frame's boxes to its GT agents and build the probe samples; updates ``history`` and ``counts``.

    ``agents``: the sample's ``vip3d.data.GTAgent`` list; ``frame_index``: keyframe index in the
    scene; ``history``: per scene, key -> {frame_index: (2,) global centre}, keyed by ("track", id)
    or, without track ids, ("instance", token) of the matched GT agent; ``counts``: class name ->
    COUNTS, within MAX_RANGE_M of the ego: boxes reported, GT agents, GT agents matched, and those
    of them with a label (the samples).
    """
    r, t = T_global_ego[:3, :3], T_global_ego[:3, 3]
    glob = frame.boxes[:, :3] @ r.T + t if len(frame.boxes) else np.zeros((0, 3))
    ego_xy, out = t[:2], []
    keys = {} if frame.track_ids is None else {j: ("track", int(i)) for j, i in enumerate(frame.track_ids)}
    past_k = [frame_index - 1 - i for i in range(HISTORY)]
    for label, name in enumerate(CLASS_NAMES):
        pi = np.flatnonzero(frame.labels == label)
        gt = [a for a in agents if a.label == label]
        gt_xy = np.array([a.translation[:2] for a in gt], dtype=np.float64).reshape(-1, 2)
        match = match_agents(glob[pi, :2], gt_xy, MATCH_THRESHOLD_M)  # (G,) index into pi or -1
        dist = np.linalg.norm(gt_xy - ego_xy, axis=1)
        c = counts.setdefault(name, dict.fromkeys(COUNTS, 0))
        c["reported"] += int((np.linalg.norm(glob[pi, :2] - ego_xy, axis=1) < MAX_RANGE_M).sum())
        c["gt"] += int((dist < MAX_RANGE_M).sum())
        for g in np.flatnonzero(match >= 0):
            j, a = int(pi[match[g]]), gt[g]
            key = keys.setdefault(j, ("instance", a.instance_token))
            if dist[g] >= MAX_RANGE_M:
                continue
            c["matched"] += 1
            labels = agent_labels(a.label, a.category, a.cue, None if a.intent is None else a.intent.get("intent"),
                                  a.yaw, location, watch_rad)
            if not labels:
                continue
            c["samples"] += 1
            past = history.get(key, {})
            past_xy = np.array([past.get(k, (0.0, 0.0)) for k in past_k], dtype=np.float64)
            feats = box_features(frame.boxes[j], past_xy, np.array([k in past for k in past_k]), T_global_ego)
            out.append(ProbeSample(scene, a.sample_token, a.instance_token, label, float(dist[g]),
                                   frame.queries[j].copy(), feats, labels))
    for j, key in keys.items():
        history.setdefault(key, {})[frame_index] = glob[j, :2].copy()
    return out


# ---------------------------------------------------------------------------------------- fitting

@dataclass(frozen=True)
class LinearProbe:
    """A fitted multinomial logistic regression on standardised features.

    Attributes:
        mean, std: (F,) standardisation of the fit split. weight: (F, C). bias: (C,).
    """

    mean: np.ndarray
    std: np.ndarray
    weight: np.ndarray
    bias: np.ndarray

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N,) predicted class of features X (N, F)."""
        z = ((np.asarray(X, dtype=np.float64) - self.mean) / self.std) @ self.weight + self.bias
        return np.argmax(z, axis=1)


def fit_probe(X: np.ndarray, y: np.ndarray, n_classes: int, l2: float = 1e-2, max_iter: int = 500) -> LinearProbe:
    """Class-balanced, L2-penalised multinomial logistic regression, full-batch LBFGS in float64.

    Minimises sum_i w_i CE(W^T z_i + b, y_i) / sum_i w_i + l2 / 2 ||W||^2 over standardised
    features z = (x - mean) / std (fit split; a constant feature keeps std 1), with w_i = 1 / n_{y_i}
    (every class present weighs the same). Zero start, so the result is deterministic.
    """
    import torch  # here, not at the top: `vip3d probe --help` reads this module

    X = torch.as_tensor(np.asarray(X, dtype=np.float64))
    yt = torch.as_tensor(np.asarray(y, dtype=np.int64))
    mean = X.mean(dim=0)
    std = X.std(dim=0, unbiased=False)
    std = torch.where(std > 1e-12, std, torch.ones_like(std))
    Z = (X - mean) / std
    counts = torch.bincount(yt, minlength=n_classes).double()
    w = 1.0 / counts[yt]
    w = w / w.sum()
    W = torch.zeros(X.shape[1], n_classes, dtype=torch.float64, requires_grad=True)
    b = torch.zeros(n_classes, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([W, b], lr=1.0, max_iter=max_iter, history_size=20, tolerance_grad=1e-9,
                            tolerance_change=1e-12, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        ce = torch.nn.functional.cross_entropy(Z @ W + b, yt, reduction="none")
        loss = (w * ce).sum() + 0.5 * l2 * (W * W).sum()
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    return LinearProbe(mean.numpy(), std.numpy(), W.detach().numpy(), b.detach().numpy())


def balanced_accuracy(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> tuple[float, list[float | None]]:
    """Mean per-class recall over the classes present in ``y_true``, and each class's recall (None: absent)."""
    y_true, y_pred = np.asarray(y_true), np.asarray(y_pred)
    recalls = [float(np.mean(y_pred[y_true == c] == c)) if np.any(y_true == c) else None for c in range(n_classes)]
    present = [r for r in recalls if r is not None]
    return (float(np.mean(present)) if present else float("nan")), recalls


def probe_task(features_fit: dict[str, np.ndarray], y_fit: np.ndarray, features_eval: dict[str, np.ndarray],
               y_eval: np.ndarray, classes: tuple[str, ...], l2: float = 1e-2) -> dict:
    """Counts, chance and each feature set's balanced accuracy of one task in one band.

    ``features_*``: feature-set name -> (N, F) of the fit / eval samples (the same names in both).
    Chance is 1 / (classes present in eval): the best balanced accuracy of any label-blind guess.
    Skipped (with the reason; accuracies None) with fewer than 2 classes in fit or in eval.
    """
    y_fit, y_eval = np.asarray(y_fit, dtype=np.int64), np.asarray(y_eval, dtype=np.int64)
    n = len(classes)
    fit_counts = np.bincount(y_fit, minlength=n)
    eval_counts = np.bincount(y_eval, minlength=n)
    present = int((eval_counts > 0).sum())
    res = {"fit_n": int(len(y_fit)), "eval_n": int(len(y_eval)),
           "fit_counts": {c: int(k) for c, k in zip(classes, fit_counts)},
           "eval_counts": {c: int(k) for c, k in zip(classes, eval_counts)},
           "chance": 1.0 / present if present else None, "skipped": None}
    if (fit_counts > 0).sum() < 2:
        res["skipped"] = f"{int((fit_counts > 0).sum())} class(es) in fit, a probe needs 2"
    elif present < 2:
        res["skipped"] = f"{present} class(es) in eval, balanced accuracy needs 2"
    for name in features_fit:
        if res["skipped"] is not None:
            res[name] = None
            continue
        probe = fit_probe(features_fit[name], y_fit, n, l2)
        ba, recalls = balanced_accuracy(y_eval, probe.predict(features_eval[name]), n)
        res[name] = {"balanced_accuracy": ba, "recall": dict(zip(classes, recalls))}
    return res


def probe_report(fit: list[ProbeSample], evaluate: list[ProbeSample], l2: float = 1e-2) -> dict:
    """task -> {"agent_class", "classes", "ambiguous_only", "bands": band -> ``probe_task``}."""
    out, dim = {}, next((s.queries.shape[0] for s in fit + evaluate), 0)
    for name, task in TASKS.items():
        bands = {}
        for band, lo, hi in BANDS:
            sets = []
            for samples in (fit, evaluate):
                sel = [s for s in samples if name in s.labels and lo <= s.distance_m < hi]
                feats = {"queries": np.array([s.queries for s in sel], dtype=np.float64).reshape(len(sel), dim),
                         "box": np.array([s.box for s in sel], dtype=np.float64).reshape(len(sel), BOX_FEATURES)}
                sets.append((feats, np.array([s.labels[name] for s in sel], dtype=np.int64)))
            (ff, yf), (fe, ye) = sets
            bands[band] = probe_task(ff, yf, fe, ye, task.classes, l2)
        out[name] = {"agent_class": CLASS_NAMES[task.agent_label], "classes": list(task.classes),
                     "ambiguous_only": task.ambiguous_only, "bands": bands}
    return out


def format_table(report: dict) -> str:
    """A readable table of ``probe_report``: per task and band the counts, chance, and the balanced
    accuracy of the query and the box probe with their per-class recalls (in the task's class order)."""
    head = (f"{'task':<27}{'band':<6}{'fit n':>6}{'eval n':>7}  {'eval per class':<16}{'chance':>6}  "
            f"{'queries (recall per class)':<33}{'box (recall per class)'}")
    lines = [head, "-" * (len(head) + 10)]

    def cell(r):
        recalls = "/".join("–" if v is None else f"{v:.2f}" for v in r["recall"].values())
        return f"{r['balanced_accuracy']:.3f} ({recalls})"

    for name, task in report.items():
        lines.append(f"{name} [{' / '.join(task['classes'])}]" + (", ambiguous agents" if task["ambiguous_only"]
                                                                     else ""))
        for band, r in task["bands"].items():
            per = "/".join(str(v) for v in r["eval_counts"].values())
            chance = "–" if r["chance"] is None else f"{r['chance']:.3f}"
            line = f"{'':<27}{band:<6}{r['fit_n']:>6}{r['eval_n']:>7}  {per:<16}{chance:>6}  "
            line += f"skipped: {r['skipped']}" if r["skipped"] else f"{cell(r['queries']):<33}{cell(r['box'])}"
            lines.append(line)
    return "\n".join(lines)
