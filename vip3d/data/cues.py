"""Cue attributes: the per-box visual cue states a SimScenes dataset records, as class indices.

A SimScenes dataset carries ``simscenes_cues.json`` (one record per annotation: turn signal switch,
whether the indicator lamps are lit at this instant, brake lights, a pedestrian's head yaw). The
detector's cue head (``HeadConfig.cue_head``) and the query probes (vip3d/probe.py) read them as
three attributes, each a small set of classes of what one image can show:

    indicator  vehicles: none / left / right / both lit now (hazard; a dark blink phase is none)
    brake      vehicles: off / on
    head       pedestrians: ahead / left / right, the head's yaw relative to the body (box) yaw,
               turned when beyond ``HEAD_TURNED_RAD``

``gt_cues`` (B, M, 3) holds the class of each attribute, ``gt_cues_valid`` (B, M, 3) whether it
applies (a vehicle has no head cue, a pedestrian no lamps; real nuScenes has no cue tables).
"""
from __future__ import annotations

import math

import numpy as np

#: attribute name -> its classes, in ``gt_cues`` column order.
CUE_ATTRIBUTES: dict[str, tuple[str, ...]] = {
    "indicator": ("none", "left", "right", "both"),
    "brake": ("off", "on"),
    "head": ("ahead", "left", "right"),
}
INDICATOR, BRAKE, HEAD = 0, 1, 2
#: the attributes that apply to each vip3d class (0 vehicle, 1 pedestrian)
CLASS_ATTRIBUTES: tuple[tuple[int, ...], ...] = ((INDICATOR, BRAKE), (HEAD,))
#: per attribute, the class each class becomes in the left/right mirrored world
MIRRORED: tuple[tuple[int, ...], ...] = ((0, 2, 1, 3), (0, 1), (0, 2, 1))
#: a head turned further than this from its body's yaw is looking left / right [rad]. SimScenes turns
#: a waiting pedestrian's head 1.3 rad towards the traffic (plus 0.15 rad jitter): half way.
HEAD_TURNED_RAD = 0.65


def cue_logit_slices() -> list[slice]:
    """Where each attribute's logits sit in the cue head's concatenated output."""
    out, start = [], 0
    for classes in CUE_ATTRIBUTES.values():
        out.append(slice(start, start + len(classes)))
        start += len(classes)
    return out


NUM_CUE_LOGITS = sum(len(c) for c in CUE_ATTRIBUTES.values())


def indicator_class(record: dict) -> int:
    """The indicator class of a cue record: which lamps are lit at this instant."""
    if not record.get("indicator_lit"):
        return 0
    signal = record.get("turn_signal") or "off"
    return {"left": 1, "right": 2, "hazard": 3}.get(signal, 0)


def head_class(head_yaw: float, body_yaw: float, turned_rad: float = HEAD_TURNED_RAD) -> int:
    """ahead (0), left (1) or right (2): the head's yaw relative to the body, both [rad] in one frame,
    turned from ``turned_rad`` on."""
    rel = (head_yaw - body_yaw + math.pi) % (2 * math.pi) - math.pi
    if rel >= turned_rad:
        return 1
    if rel <= -turned_rad:
        return 2
    return 0


def cue_classes(record: dict | None, label: int, body_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(3,) int64 classes and (3,) bool validity of one annotation's cue attributes.

    ``record``: its simscenes_cues.json record (None: no cue tables, nothing valid); ``label``:
    its vip3d class; ``body_yaw``: its box yaw [rad, global], the frame of the record's head yaw.
    """
    classes, valid = np.zeros(3, dtype=np.int64), np.zeros(3, dtype=bool)
    if record is None:
        return classes, valid
    if label == 0:
        classes[INDICATOR], classes[BRAKE] = indicator_class(record), int(bool(record.get("brake")))
        valid[INDICATOR] = valid[BRAKE] = True
    elif record.get("head_yaw") is not None:
        classes[HEAD], valid[HEAD] = head_class(float(record["head_yaw"]), body_yaw), True
    return classes, valid


def mirror_cues(classes: np.ndarray) -> np.ndarray:
    """(..., 3) cue classes in the left/right mirrored world (left and right swap)."""
    out = classes.copy()
    for a, table in enumerate(MIRRORED):
        out[..., a] = np.asarray(table)[classes[..., a]]
    return out


def cue_class_counts(reader, scene_names: list[str]) -> list[np.ndarray]:
    """Per attribute, (classes,) counts of the annotations of ``scene_names`` it applies to.

    ``reader``: a vip3d.data.NuScenesReader (typed loosely: this module stays free of the reader).
    """
    counts = [np.zeros(len(c), dtype=np.int64) for c in CUE_ATTRIBUTES.values()]
    for name in scene_names:
        for token in reader.scene(name).sample_tokens:
            for ann in reader.annotations(token):
                classes, valid = cue_classes(reader.cues.get(ann.token), ann.label, ann.yaw)
                for k in np.flatnonzero(valid):
                    counts[k][classes[k]] += 1
    return counts


def balanced_weights(counts: np.ndarray, max_weight: float = 10.0) -> np.ndarray:
    """(classes,) cross-entropy weights n / (classes x n_c), capped at ``max_weight`` (an unseen class: the cap).

    Balanced: every class then weighs as much as the others in total, up to the cap (a lamp lit on
    both sides, hazard lights, is very rare).
    """
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum()
    with np.errstate(divide="ignore"):
        w = np.where(counts > 0, total / (len(counts) * np.maximum(counts, 1)), max_weight)
    return np.minimum(w, max_weight) if total > 0 else np.ones_like(counts)


def cue_one_hot(classes: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(..., NUM_CUE_LOGITS) one-hot per attribute of (..., 3) cue classes, zeros where not ``valid`` (..., 3)."""
    classes, valid = np.asarray(classes), np.asarray(valid, dtype=bool)
    out = np.zeros(classes.shape[:-1] + (NUM_CUE_LOGITS,))
    for a, sl in enumerate(cue_logit_slices()):
        out[..., sl] = np.eye(sl.stop - sl.start)[classes[..., a]] * valid[..., a, None]
    return out


def cue_probabilities(logits: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(N, NUM_CUE_LOGITS) per-attribute softmax of cue-head logits (N, NUM_CUE_LOGITS), zeros for the
    attributes a box's class ``labels`` (N,) does not have (``CLASS_ATTRIBUTES``)."""
    logits = np.asarray(logits, dtype=np.float64).reshape(-1, NUM_CUE_LOGITS)
    out = np.zeros_like(logits)
    for a, sl in enumerate(cue_logit_slices()):
        z = np.exp(logits[:, sl] - logits[:, sl].max(axis=1, keepdims=True))
        applies = np.array([a in CLASS_ATTRIBUTES[int(lbl)] for lbl in np.asarray(labels).reshape(-1)], dtype=bool)
        out[:, sl] = z / z.sum(axis=1, keepdims=True) * applies[:, None]
    return out


def mean_cues(vectors: np.ndarray) -> np.ndarray:
    """(NUM_CUE_LOGITS,) per attribute, the mean of (F, NUM_CUE_LOGITS) per-frame cue vectors (class
    probabilities or one-hots) over the frames where that attribute is known (its slice not all
    zero); zeros where no frame knows it.

    An indicator blinks: one keyframe often catches the dark phase (class none), a few of them the
    lit share."""
    vectors = np.asarray(vectors, dtype=np.float64).reshape(-1, NUM_CUE_LOGITS)
    out = np.zeros(NUM_CUE_LOGITS)
    for sl in cue_logit_slices():
        known = vectors[:, sl].sum(axis=1) > 0
        if known.any():
            out[sl] = vectors[known, sl].mean(axis=0)
    return out
