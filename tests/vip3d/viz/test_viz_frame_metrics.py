"""Per-keyframe figures of a recording, on hand-built agents with known errors."""
import math

import numpy as np

from vip3d.viz.frame_metrics import frame_metrics
from vip3d.viz.results import PredictedAgent
from vip3d.viz.scene import AgentView


def agent(xy, cls, future):
    future = np.asarray(future, dtype=float)
    return AgentView("a", "i", 0, "vehicle.car" if cls == "vehicle" else "human.pedestrian.adult", cls,
                     np.array([xy[0], xy[1], 0.8]), np.array([1.9, 4.5, 1.6]), np.array([1.0, 0, 0, 0]),
                     0.0, future, np.ones(len(future), dtype=bool), None)


def pred(xy, cls, score, trajs, scores):
    return PredictedAgent(np.array([xy[0], xy[1], 0.8]), np.array([1.9, 4.5, 1.6]), 0.0, cls, score, "1",
                          np.asarray(trajs, dtype=float), np.asarray(scores, dtype=float))


def test_match_and_errors():
    t = np.arange(1, 13, dtype=float)
    car_future = np.stack([t, np.zeros(12)], axis=1)  # straight along +x, 1 m per step
    gts = (agent((0, 0), "vehicle", car_future), agent((50, 50), "pedestrian", np.zeros((12, 2))))
    preds = [
        # 1.5 m from the car: matched; mode 0 is 1 m to the side all along, mode 1 3 m.
        pred((1.5, 0), "vehicle", 0.9, [car_future + [0, 1], car_future + [0, 3]], [0.5, 0.5]),
        pred((0.5, 0), "pedestrian", 0.8, [car_future], [1.0]),  # wrong class: no match
        pred((0, 0), "vehicle", 0.2, [car_future], [1.0]),  # below the 0.3 threshold
        pred((10, 0), "vehicle", 0.7, [car_future], [1.0]),  # 10 m from any truth
    ]
    m = frame_metrics(gts, preds, score_threshold=0.3)
    assert m["num_gt"] == 2 and m["num_pred"] == 3 and m["num_matched"] == 1
    assert m["min_ade_m"] == 1.0 and m["min_fde_m"] == 1.0


def test_nothing_matched_is_nan():
    m = frame_metrics((), [], 0.3)
    assert m["num_gt"] == 0 and math.isnan(m["min_ade_m"]) and math.isnan(m["min_fde_m"])
