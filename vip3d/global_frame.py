"""Ego-frame outputs in the global frame: what `vip3d predict` and the traditional pipelines write
into a results file (each sample's float64 ego pose, ``T_global_ego``)."""
from __future__ import annotations

import numpy as np

from vip3d.data.geometry import matrix_to_quat
from vip3d.metrics.results_file import SamplePredictions


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation about +z by ``yaw`` [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ego_to_global(boxes: np.ndarray, trajectories: np.ndarray, T_global_ego: np.ndarray):
    """Boxes (N, 9) [x, y, z, w, l, h, yaw, vx, vy] and trajectories (N, K, T, 2) of the ego frame, in global.

    Returns translation (N, 3), size_wlh (N, 3), rotation (N, 4) (w, x, y, z), velocity (N, 2),
    trajectories (N, K, T, 2). Trajectory points are taken at the box centre's height.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)
    trajectories = np.asarray(trajectories, dtype=np.float64)
    r, t = T_global_ego[:3, :3], T_global_ego[:3, 3]
    translation = boxes[:, :3] @ r.T + t
    rotation = np.array([matrix_to_quat(r @ yaw_matrix(y)) for y in boxes[:, 6]]).reshape(-1, 4)
    velocity = boxes[:, 7:9] @ r[:2, :2].T
    if len(boxes):
        pts = np.concatenate([trajectories, np.broadcast_to(boxes[:, None, None, 2:3], trajectories.shape[:-1] + (1,))],
                             axis=-1)
        trajs = (pts @ r.T + t)[..., :2]
    else:
        trajs = trajectories.reshape(0, *trajectories.shape[1:]) if trajectories.ndim == 4 else np.zeros((0, 0, 0, 2))
    return translation, boxes[:, 3:6].copy(), rotation, velocity, trajs


def frame_prediction_to_global(pred, T_global_ego: np.ndarray) -> SamplePredictions:
    """A ``vip3d.inference.FramePrediction`` (ego frame, torch) as global-frame SamplePredictions."""
    boxes = pred.boxes.detach().cpu().double().numpy()
    trajs = pred.trajectories.detach().cpu().double().numpy()
    translation, size, rotation, velocity, trajs = ego_to_global(boxes, trajs, T_global_ego)
    scores = pred.scores.detach().cpu().double().numpy()
    ids = np.empty(len(scores), dtype=object)
    ids[:] = [str(int(i)) for i in pred.track_ids.detach().cpu().numpy()]
    return SamplePredictions(translation, size, rotation, velocity,
                             pred.labels.detach().cpu().numpy().astype(np.int64), scores, ids, scores.copy(),
                             trajs, pred.traj_scores.detach().cpu().double().numpy())
