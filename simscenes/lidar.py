"""A LIDAR_TOP point cloud made from the six rendered depth images, and points-in-box counts.

There is no lidar in the simulated rig; nuScenes keys its samples on LIDAR_TOP and devkit functions
expect a cloud there, so one is built from what the cameras saw: every `stride`-th depth pixel of
each camera is unprojected (OpenCV pinhole, pixel centres at integer coordinates) and moved into the
LIDAR_TOP frame. The file layout is nuScenes' .pcd.bin: float32 (N, 5) x, y, z, intensity, ring.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from renderers.rig import CameraRig, yaw_rotation

# nuScenes' LIDAR_TOP mount (translation [m] in the ego frame, x right / y forward / z up axes,
# i.e. yawed -90 deg from the ego frame) so that code written for real nuScenes sees the same frame.
LIDAR_TRANSLATION_M = (0.943713, 0.0, 1.84023)
LIDAR_YAW_RAD = -math.pi / 2
# Elevation span of the 32 rings of nuScenes' HDL-32E [deg].
RING_ELEVATION_DEG = (-30.67, 10.67)


def T_ego_lidar() -> np.ndarray:
    """(4, 4) LIDAR_TOP -> ego transform."""
    T = np.eye(4)
    T[:3, :3] = yaw_rotation(LIDAR_YAW_RAD)
    T[:3, 3] = LIDAR_TRANSLATION_M
    # Exact zeros/ones instead of 6e-17 so that the written quaternion is the same everywhere.
    T[:3, :3] = np.round(T[:3, :3], 12)
    return T


@dataclass(frozen=True)
class PointCloud:
    """A depth-made cloud of one keyframe.

    Attributes:
        points: (N, 5) float32 x, y, z [m] in the LIDAR_TOP frame, intensity [0, 255], ring [0, rings).
        instance: (N,) int32 instance id of the surface each point hit (0 = background).
    """

    points: np.ndarray
    instance: np.ndarray

    def to_bytes(self) -> bytes:
        """The .pcd.bin bytes (little-endian float32, row-major N x 5)."""
        return np.ascontiguousarray(self.points, dtype="<f4").tobytes()


def depth_to_cloud(rig: CameraRig, depths, rgbs, instances, stride: int, max_range_m: float,
                   num_rings: int = 32) -> PointCloud:
    """Unproject every `stride`-th pixel of each camera's depth (H, W) [m, 0 = nothing] into LIDAR_TOP.

    `depths`, `rgbs` (H, W, 3) uint8 and `instances` (H, W) int32 are in rig order. Intensity is the
    pixel's grey value; ring is the elevation bin of the point seen from the lidar.
    """
    T_lidar_ego = np.linalg.inv(T_ego_lidar())
    chunks, ids = [], []
    for cam, depth, rgb, inst in zip(rig.cameras, depths, rgbs, instances):
        off = stride // 2
        v, u = np.mgrid[off:cam.height:stride, off:cam.width:stride]
        z = depth[off::stride, off::stride].astype(np.float64)
        keep = z > 0
        u, v, z = u[keep].astype(np.float64), v[keep].astype(np.float64), z[keep]
        K = cam.K
        x_cam = (u - K[0, 2]) / K[0, 0] * z
        y_cam = (v - K[1, 2]) / K[1, 1] * z
        p_cam = np.stack([x_cam, y_cam, z, np.ones_like(z)], axis=1)
        T = T_lidar_ego @ cam.T_ego_cam
        p = p_cam @ T[:3].T  # (n, 3) lidar frame
        grey = rgb[off::stride, off::stride][keep].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
        chunks.append(np.concatenate([p, grey[:, None]], axis=1))
        ids.append(inst[off::stride, off::stride][keep].astype(np.int32))
    pts = np.concatenate(chunks) if chunks else np.zeros((0, 4))
    inst_all = np.concatenate(ids) if ids else np.zeros((0,), np.int32)
    rng = np.linalg.norm(pts[:, :3], axis=1)
    keep = rng <= max_range_m
    pts, inst_all, rng = pts[keep], inst_all[keep], rng[keep]
    elev = np.degrees(np.arctan2(pts[:, 2], np.maximum(np.linalg.norm(pts[:, :2], axis=1), 1e-9)))
    lo, hi = RING_ELEVATION_DEG
    ring = np.clip(np.floor((elev - lo) / (hi - lo) * num_rings), 0, num_rings - 1)
    out = np.concatenate([pts, ring[:, None]], axis=1).astype(np.float32)
    return PointCloud(points=out, instance=inst_all)


def points_in_boxes(points_global: np.ndarray, centers: np.ndarray, sizes_wlh: np.ndarray,
                    yaws: np.ndarray) -> np.ndarray:
    """(M, N) bool: point n lies inside box m (boxes yawed about +z, length along the heading).

    points_global (N, 3), centers (M, 3), sizes_wlh (M, 3), yaws (M,); boundaries count as inside.
    """
    M, N = len(centers), len(points_global)
    out = np.zeros((M, N), dtype=bool)
    for m in range(M):
        d = points_global - centers[m]
        w, l, h = sizes_wlh[m]
        near = (np.abs(d[:, 0]) <= 0.5 * (w + l)) & (np.abs(d[:, 1]) <= 0.5 * (w + l))
        if not near.any():
            continue
        c, s = math.cos(yaws[m]), math.sin(yaws[m])
        dn = d[near]
        x = c * dn[:, 0] + s * dn[:, 1]
        y = -s * dn[:, 0] + c * dn[:, 1]
        inside = (np.abs(x) <= l / 2) & (np.abs(y) <= w / 2) & (np.abs(dn[:, 2]) <= h / 2)
        out[m, np.flatnonzero(near)[inside]] = True
    return out
