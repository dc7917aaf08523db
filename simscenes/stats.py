"""How much of an ambiguous agent's intent is readable from its past motion, and how much from cues.

For each agent with a decision inside the scene we take its last ambiguous keyframe (the moment just
before the manoeuvre starts) with 2 s of history, and fit two small classifiers on training scenes:

- motion: the last 2 s of trajectory in the agent's own frame at that keyframe (4 past positions,
  x forward / y left, and their headings relative to now);
- cues: over the same 2 s, the fraction of keyframes with the left / right indicator lit and with the
  brake lit (vehicles), or the mean cos / sin / |.| of the head yaw relative to the body, which at the
  kerb faces along the crossing (pedestrians).

Both are multinomial logistic regressions (numpy + scipy.optimize, L2, class-balanced weights) scored
by balanced accuracy (mean per-class recall) on validation scenes. Groups: "vehicle_junction"
(left / straight / right where the lane allows more than one), "vehicle_lane_change" (arterial:
keep / change left / change right), "pedestrian" (cross / wait), and "vehicle_turn" (the junction
vehicles as turn vs straight).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from simscenes.errors import UserError

HISTORY = 4  # keyframes before the current one (2 s at 2 Hz)
GROUP_CLASSES = {
    "vehicle_junction": ("left", "straight", "right"),
    "vehicle_lane_change": ("lane_change_left", "straight", "lane_change_right"),
    "pedestrian": ("cross", "wait"),
    "vehicle_turn": ("turn", "straight"),  # vehicle_junction with left and right merged
}
DERIVED = {"vehicle_turn": ("vehicle_junction", {"left": "turn", "right": "turn", "straight": "straight"})}


@dataclass
class AgentTrack:
    """One agent's keyframes (K of them, time order) with its cue ground truth.

    Attributes:
        scene: scene name; instance: instance key; group: see GROUP_CLASSES; intent: the label.
        xy: (K, 2) global position [m]; yaw: (K,) [rad].
        left_lit / right_lit / brake: (K,) bool lamp states; head_yaw: (K,) global head yaw, nan if none.
        ambiguous: (K,) bool, CueState.ambiguous.
    """

    scene: str
    instance: str
    group: str
    intent: str
    xy: np.ndarray
    yaw: np.ndarray
    left_lit: np.ndarray
    right_lit: np.ndarray
    brake: np.ndarray
    head_yaw: np.ndarray
    ambiguous: np.ndarray


def group_of(category: str, intent: str, town_name: str) -> str | None:
    """Which readability group an agent belongs to (None: not an intent-carrying agent)."""
    if category.startswith("human.pedestrian"):
        return "pedestrian" if intent in ("cross", "wait") else None
    if not category.startswith("vehicle") or intent in ("parked", "static"):
        return None
    return "vehicle_lane_change" if "arterial" in town_name else "vehicle_junction"


def decision_index(track: AgentTrack) -> int | None:
    """Index of the last ambiguous keyframe followed by a non-ambiguous one, with full history."""
    amb = track.ambiguous
    for k in range(len(amb) - 2, HISTORY - 1, -1):
        if amb[k] and not amb[k + 1] and amb[k - HISTORY:k + 1].all():
            return k
    return None


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def motion_features(track: AgentTrack, k: int) -> np.ndarray:
    """(12,) past positions (4 x 2) and headings (4) in the agent's frame at keyframe k."""
    c, s = np.cos(track.yaw[k]), np.sin(track.yaw[k])
    rel = track.xy[k - HISTORY:k] - track.xy[k]
    local = np.stack([rel @ np.array([c, s]), rel @ np.array([-s, c])], axis=1)
    return np.concatenate([local.ravel(), _wrap(track.yaw[k - HISTORY:k] - track.yaw[k])])


def cue_features(track: AgentTrack, k: int) -> np.ndarray:
    """(3,) cue features over keyframes k-HISTORY..k (see the module docstring)."""
    sl = slice(k - HISTORY, k + 1)
    if track.group == "pedestrian":
        rel = _wrap(np.nan_to_num(track.head_yaw[sl] - track.yaw[sl]))
        return np.array([np.cos(rel).mean(), np.sin(rel).mean(), np.abs(rel).mean()])
    return np.array([track.left_lit[sl].mean(), track.right_lit[sl].mean(), track.brake[sl].mean()])


def fit_logreg(X: np.ndarray, y: np.ndarray, n_classes: int, l2: float = 1e-2) -> tuple[np.ndarray, np.ndarray]:
    """Class-balanced multinomial logistic regression; returns (W (F, C), b (C,)) on standardised X."""
    n, f = X.shape
    counts = np.bincount(y, minlength=n_classes).astype(float)
    w_s = (n / (n_classes * np.maximum(counts, 1.0)))[y]  # (N,) balanced sample weights
    Y = np.eye(n_classes)[y]

    def loss(theta):
        W, b = theta[:f * n_classes].reshape(f, n_classes), theta[f * n_classes:]
        z = X @ W + b
        z -= z.max(axis=1, keepdims=True)
        logp = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
        p = np.exp(logp)
        val = -(w_s * (Y * logp).sum(axis=1)).sum() / n + 0.5 * l2 * (W ** 2).sum()
        g = (w_s[:, None] * (p - Y)) / n
        return val, np.concatenate([(X.T @ g + l2 * W).ravel(), g.sum(axis=0)])

    res = minimize(loss, np.zeros(f * n_classes + n_classes), jac=True, method="L-BFGS-B")
    return res.x[:f * n_classes].reshape(f, n_classes), res.x[f * n_classes:]


def balanced_accuracy(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> float:
    """Mean per-class recall over the classes present in y_true."""
    recalls = [np.mean(y_pred[y_true == c] == c) for c in range(n_classes) if np.any(y_true == c)]
    return float(np.mean(recalls)) if recalls else float("nan")


def _classify(Xtr, ytr, Xva, yva, n_classes) -> float:
    mu, sd = Xtr.mean(axis=0), Xtr.std(axis=0) + 1e-6
    W, b = fit_logreg((Xtr - mu) / sd, ytr, n_classes)
    pred = np.argmax(((Xva - mu) / sd) @ W + b, axis=1)
    return balanced_accuracy(yva, pred, n_classes)


def intent_readability(tracks: list[AgentTrack], train_scenes, val_scenes) -> dict:
    """Per group: sample counts and balanced accuracies of the motion-only and the cue classifier."""
    train, val = set(train_scenes), set(val_scenes)
    out = {}
    for group, classes in GROUP_CLASSES.items():
        rows = {"train": ([], [], []), "val": ([], [], [])}
        source, relabel = DERIVED.get(group, (group, None))
        for tr in tracks:
            intent = relabel.get(tr.intent, tr.intent) if relabel else tr.intent
            if tr.group != source or intent not in classes:
                continue
            split = "train" if tr.scene in train else "val" if tr.scene in val else None
            k = decision_index(tr) if split else None
            if k is None:
                continue
            m, c, y = rows[split]
            m.append(motion_features(tr, k)), c.append(cue_features(tr, k)), y.append(classes.index(intent))
        (mtr, ctr, ytr), (mva, cva, yva) = rows["train"], rows["val"]
        res = {"classes": list(classes), "n_train": len(ytr), "n_val": len(yva),
               "val_class_counts": [int(np.sum(np.array(yva) == i)) for i in range(len(classes))],
               "chance": 1.0 / len(classes), "motion_accuracy": None, "cue_accuracy": None}
        present = len(set(ytr)) >= 2 and len(yva) > 0
        if present:
            ytr_a, yva_a = np.array(ytr), np.array(yva)
            res["motion_accuracy"] = _classify(np.array(mtr), ytr_a, np.array(mva), yva_a, len(classes))
            res["cue_accuracy"] = _classify(np.array(ctr), ytr_a, np.array(cva), yva_a, len(classes))
        out[group] = res
    return out


def tracks_from_records(records) -> list[AgentTrack]:
    """AgentTracks from simscenes.scene.SceneRecords (no dataset on disk needed)."""
    tracks = []
    for rec in records:
        per: dict[int, list] = {}
        for kf in rec.keyframes:
            for a in kf.agents:
                per.setdefault(a.instance_id, []).append(a)
        for iid in sorted(per):
            states = per[iid]
            intent = rec.intents[iid].intent if iid in rec.intents else states[0].cue.intent
            group = group_of(states[0].category, intent, rec.town_name)
            if group is None:
                continue
            tracks.append(AgentTrack(
                scene=rec.name, instance=str(iid), group=group, intent=intent,
                xy=np.array([a.translation[:2] for a in states]), yaw=np.array([a.yaw for a in states]),
                left_lit=np.array([a.visual.lamps.left_indicator_lit for a in states]),
                right_lit=np.array([a.visual.lamps.right_indicator_lit for a in states]),
                brake=np.array([a.cue.brake for a in states]),
                head_yaw=np.array([np.nan if a.cue.head_yaw is None else a.cue.head_yaw for a in states]),
                ambiguous=np.array([a.cue.ambiguous for a in states])))
    return tracks


def _load(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: missing; is this a simscenes dataset (simscenes generate --out ...)?") from None
    except json.JSONDecodeError as err:
        raise UserError(f"{path}: not valid JSON ({err.msg} at line {err.lineno})") from None


def tracks_from_dataset(root: str | Path) -> tuple[list[AgentTrack], dict[str, list[str]]]:
    """AgentTracks and the train/val split of a written dataset (nuScenes tables + simscenes_*.json)."""
    root = Path(root)
    dirs = sorted(p for p in root.glob("v1.0-*") if p.is_dir()) if root.is_dir() else []
    if not dirs:
        raise UserError(f"{root}: no v1.0-* table folder found; pass the dataset root")
    tdir = dirs[0]
    scenes = {s["token"]: s for s in _load(tdir / "scene.json")}
    logs = {lg["token"]: lg for lg in _load(tdir / "log.json")}
    samples = {s["token"]: s for s in _load(tdir / "sample.json")}
    instances = {i["token"]: i for i in _load(tdir / "instance.json")}
    categories = {c["token"]: c["name"] for c in _load(tdir / "category.json")}
    anns = _load(tdir / "sample_annotation.json")
    cues = {c["sample_annotation_token"]: c for c in _load(tdir / "simscenes_cues.json")}
    intents = {i["instance_token"]: i for i in _load(tdir / "simscenes_intents.json")}
    splits = _load(tdir / "simscenes_splits.json")
    per: dict[str, list] = {}
    for a in anns:
        per.setdefault(a["instance_token"], []).append(a)
    tracks = []
    for inst_tok in sorted(per):
        rows = sorted(per[inst_tok], key=lambda a: samples[a["sample_token"]]["timestamp"])
        inst = instances.get(inst_tok)
        if inst is None or inst_tok not in intents:
            raise UserError(f"{tdir}: instance {inst_tok} has no instance or simscenes_intents record")
        scene = scenes[samples[rows[0]["sample_token"]]["scene_token"]]
        town = logs[scene["log_token"]]["location"]
        intent = intents[inst_tok]["intent"]
        group = group_of(categories[inst["category_token"]], intent, town)
        if group is None:
            continue
        missing = [a["token"] for a in rows if a["token"] not in cues]
        if missing:
            raise UserError(f"{tdir / 'simscenes_cues.json'}: no cue record for sample_annotation {missing[0]}")
        cs = [cues[a["token"]] for a in rows]
        qs = np.array([a["rotation"] for a in rows], dtype=float)  # (K, 4) w x y z
        yaw = np.arctan2(2 * (qs[:, 0] * qs[:, 3] + qs[:, 1] * qs[:, 2]), 1 - 2 * (qs[:, 2] ** 2 + qs[:, 3] ** 2))
        tracks.append(AgentTrack(
            scene=scene["name"], instance=inst_tok, group=group, intent=intent,
            xy=np.array([a["translation"][:2] for a in rows], dtype=float), yaw=yaw,
            left_lit=np.array([c["indicator_lit"] and c["turn_signal"] in ("left", "hazard") for c in cs]),
            right_lit=np.array([c["indicator_lit"] and c["turn_signal"] in ("right", "hazard") for c in cs]),
            brake=np.array([bool(c["brake"]) for c in cs]),
            head_yaw=np.array([np.nan if c["head_yaw"] is None else c["head_yaw"] for c in cs], dtype=float),
            ambiguous=np.array([bool(c["ambiguous"]) for c in cs])))
    return tracks, splits


def format_table(results: dict) -> str:
    """A plain-text table of intent_readability results."""
    lines = [f"{'group':<22}{'classes':<46}{'n_train':>8}{'n_val':>7}{'chance':>8}{'motion':>8}{'cues':>8}"]
    fmt = lambda v: "   n/a" if v is None else f"{v:8.3f}"  # noqa: E731
    for g, r in results.items():
        lines.append(f"{g:<22}{'/'.join(r['classes']):<46}{r['n_train']:>8}{r['n_val']:>7}{r['chance']:8.3f}"
                     f"{fmt(r['motion_accuracy'])}{fmt(r['cue_accuracy'])}")
    return "\n".join(lines)
