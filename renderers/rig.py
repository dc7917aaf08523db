"""The nuScenes six-camera rig: names, intrinsics, sensor->ego extrinsics, ego->image projection.

Numbers are the published calibration of one nuScenes vehicle at 1600x900 (see DESIGN.md), with
the cameras level (no pitch/roll) and yawed exactly 0, +-55 deg (front sides), +-110 deg (back
sides) and 180 deg (back). Camera axes are OpenCV: x right, y down, z forward (optical axis).
The ego frame is x forward, y left, z up, origin on the ground under the rear axle.

This module needs only numpy: everything downstream (writer, model) imports it without OpenGL.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CAMERA_NAMES = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)

FULL_WIDTH_PX = 1600
FULL_HEIGHT_PX = 900

# name -> (f [px], cx [px], cy [px], translation in ego (x, y, z) [m], yaw [deg]) at 1600x900.
_NUSCENES_CALIBRATION = {
    "CAM_FRONT": (1266.42, 816.27, 491.51, (1.701, 0.016, 1.511), 0.0),
    "CAM_FRONT_RIGHT": (1260.85, 807.97, 495.33, (1.551, -0.493, 1.496), -55.0),
    "CAM_FRONT_LEFT": (1272.60, 826.62, 479.75, (1.524, 0.495, 1.509), 55.0),
    "CAM_BACK": (809.22, 829.22, 481.78, (0.028, 0.003, 1.579), 180.0),
    "CAM_BACK_LEFT": (1256.74, 792.11, 492.78, (1.036, 0.485, 1.591), 110.0),
    "CAM_BACK_RIGHT": (1259.51, 807.25, 501.20, (1.015, -0.481, 1.562), -110.0),
}

# Columns are the OpenCV camera axes expressed in the ego frame of a camera looking along ego +x:
# cam x (right) = ego -y, cam y (down) = ego -z, cam z (forward) = ego +x.
_R_EGO_CAM_YAW0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Camera:
    """One pinhole camera of the rig.

    Attributes:
        name: nuScenes channel name, e.g. "CAM_FRONT".
        width: image width [px].
        height: image height [px].
        K: (3, 3) intrinsics [px] at this resolution.
        T_ego_cam: (4, 4) sensor -> ego transform (maps camera-frame points, OpenCV axes, to ego).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    T_ego_cam: np.ndarray

    def __post_init__(self):
        if self.K.shape != (3, 3) or self.T_ego_cam.shape != (4, 4):
            raise ValueError(f"camera {self.name}: K must be (3,3) and T_ego_cam (4,4)")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name}: image size must be positive, got {self.width}x{self.height}")

    def ego_to_image(self) -> np.ndarray:
        """(3, 4) projection of homogeneous ego points to homogeneous pixels: K @ inv(T_ego_cam)[:3]."""
        return self.K @ np.linalg.inv(self.T_ego_cam)[:3]

    def T_cam_ego(self) -> np.ndarray:
        """(4, 4) ego -> camera transform (OpenCV axes)."""
        return np.linalg.inv(self.T_ego_cam)

    def project_ego(self, points_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) ego points; returns pixels (N, 2) and depth along the optical axis (N,) [m]."""
        pts = np.asarray(points_ego, dtype=np.float64).reshape(-1, 3)
        cam = pts @ self.T_cam_ego()[:3, :3].T + self.T_cam_ego()[:3, 3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (cam @ self.K.T)[:, :2] / z[:, None]
        return uv, z


@dataclass(frozen=True)
class CameraRig:
    """The six cameras, in CAMERA_NAMES order."""

    cameras: tuple[Camera, ...]

    def __post_init__(self):
        names = tuple(c.name for c in self.cameras)
        if len(set(names)) != len(names):
            raise ValueError(f"camera rig: duplicate camera names {names}")

    def __getitem__(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera named {name!r}; the rig has {[c.name for c in self.cameras]}")

    def __iter__(self):
        return iter(self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(c.name for c in self.cameras)


def yaw_rotation(yaw_rad: float) -> np.ndarray:
    """(3, 3) rotation about +z by `yaw_rad` (counter-clockwise seen from above)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def nuscenes_rig(scale: float = 0.25) -> CameraRig:
    """The six nuScenes cameras at 1600x900 * `scale` (default 0.25 -> 400x225), K scaled with it."""
    if not (0.0 < scale <= 4.0):
        raise ValueError(f"camera rig scale must be in (0, 4], got {scale}")
    width = int(round(FULL_WIDTH_PX * scale))
    height = int(round(FULL_HEIGHT_PX * scale))
    # Scale the intrinsics by the actual size ratio so that the image edges stay where they were.
    sx, sy = width / FULL_WIDTH_PX, height / FULL_HEIGHT_PX
    cameras = []
    for name in CAMERA_NAMES:
        f, cx, cy, t, yaw_deg = _NUSCENES_CALIBRATION[name]
        K = np.array([[f * sx, 0.0, cx * sx], [0.0, f * sy, cy * sy], [0.0, 0.0, 1.0]])
        T = np.eye(4)
        T[:3, :3] = yaw_rotation(math.radians(yaw_deg)) @ _R_EGO_CAM_YAW0
        T[:3, 3] = t
        cameras.append(Camera(name=name, width=width, height=height, K=K, T_ego_cam=T))
    return CameraRig(cameras=tuple(cameras))
