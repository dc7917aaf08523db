"""Small rigid-body helpers in numpy (quaternions are (w, x, y, z), like nuScenes)."""
from __future__ import annotations

import numpy as np


def quat_to_matrix(q_wxyz) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (w, x, y, z); normalises it first."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def yaw_to_quat(yaw_rad: float) -> list[float]:
    """Quaternion (w, x, y, z) of a rotation by ``yaw_rad`` about +z."""
    return [float(np.cos(yaw_rad / 2)), 0.0, 0.0, float(np.sin(yaw_rad / 2))]


def quat_yaw(q_wxyz) -> float:
    """Yaw about +z [rad] of a quaternion: the heading of its rotated +x axis (as the devkit does)."""
    r = quat_to_matrix(q_wxyz)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def transform(translation, rotation_wxyz) -> np.ndarray:
    """Homogeneous (4, 4) matrix of a nuScenes (translation, rotation) record: child -> parent."""
    t = np.eye(4)
    t[:3, :3] = quat_to_matrix(rotation_wxyz)
    t[:3, 3] = np.asarray(translation, dtype=np.float64)
    return t


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, without a general matrix inverse."""
    out = np.eye(4)
    r = t[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def apply(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to points (..., 3)."""
    return points @ t[:3, :3].T + t[:3, 3]


def apply_xy(t: np.ndarray, xy: np.ndarray, z: float = 0.0) -> np.ndarray:
    """Apply a (4, 4) transform to planar points (..., 2) at height ``z``; returns (..., 2)."""
    pts = np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z)], axis=-1)
    return apply(t, pts)[..., :2]


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def matrix_to_quat(r: np.ndarray) -> list[float]:
    """Quaternion (w, x, y, z), w >= 0, of a rotation matrix (3, 3) (Shepperd's method)."""
    r = np.asarray(r, dtype=np.float64)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q)
    q = q if q[0] >= 0 else -q
    return [float(v) for v in q / np.linalg.norm(q)]
