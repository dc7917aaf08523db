"""Predictions to draw, from a results JSON of `vip3d predict` (read and validated by the evaluator's
`vip3d.metrics.results_file`, so the viewer accepts exactly the files `vip3d eval` accepts).

Per sample token, a list of `PredictedAgent` (one per box, global frame), the shape drawing code wants.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.data.geometry import quat_yaw
from vip3d.metrics.results_file import CLASS_NAMES, SamplePredictions
from vip3d.metrics.results_file import load_results as load_results_file


@dataclass(frozen=True)
class PredictedAgent:
    """One predicted box at one keyframe, global frame.

    Attributes:
        translation: (3,) [m]; size_wlh: (3,) [m]; yaw [rad].
        class_name: "vehicle" | "pedestrian".
        score: detection score in [0, 1].
        track_id: tracking id as a string.
        trajectories: (K, T, 2) predicted future centres [m] (K = 0 when none were given).
        traj_scores: (K,) mode probabilities.
    """

    translation: np.ndarray
    size_wlh: np.ndarray
    yaw: float
    class_name: str
    score: float
    track_id: str
    trajectories: np.ndarray
    traj_scores: np.ndarray


@dataclass(frozen=True)
class ResultsFile:
    """A results file: its meta block and the predicted agents per sample token."""

    meta: dict
    by_sample: dict[str, list[PredictedAgent]]


def agents_of(sample: SamplePredictions) -> list[PredictedAgent]:
    """The N agents of one sample's arrays as a list."""
    return [
        PredictedAgent(sample.translation[i], sample.size_wlh[i], quat_yaw(sample.rotation[i]),
                       CLASS_NAMES[int(sample.labels[i])], float(sample.scores[i]), str(sample.tracking_ids[i]),
                       sample.trajectories[i], sample.trajectory_scores[i])
        for i in range(len(sample))
    ]


def load_results(path: Path) -> ResultsFile:
    """Read a results JSON; a missing or malformed file is a one-line `UserError` naming sample and field."""
    parsed = load_results_file(path)
    return ResultsFile(dict(parsed.meta), {t: agents_of(s) for t, s in parsed.samples.items()})
