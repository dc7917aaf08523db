"""Drawing geometry: box corners and outlines, and their projection into a camera image.

Conventions are nuScenes': quaternions (w, x, y, z); box size (width, length, height) with the
length along the box's heading (+x of the box); cameras in OpenCV axes (x right, y down, z forward).
"""
from __future__ import annotations

import numpy as np

from vip3d.data.geometry import apply, invert

# The 12 edges of a box, as index pairs into `box_corners` (bottom face 0-3, top face 4-7).
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)


def box_corners(center, size_wlh, yaw: float) -> np.ndarray:
    """(8, 3) corners of a box: centre (3,), size (w, l, h) [m], heading [rad].

    Bottom face first (front-left, rear-left, rear-right, front-right), then the top face in the same
    order, so `BOX_EDGES` 0-1 is the left side and 3-0 the front.
    """
    w, l, h = size_wlh
    x = np.array([1, -1, -1, 1]) * l / 2
    y = np.array([1, 1, -1, -1]) * w / 2
    local = np.stack(
        [np.concatenate([x, x]), np.concatenate([y, y]), np.repeat([-h / 2, h / 2], 4)], axis=1
    )
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return local @ R.T + np.asarray(center, dtype=np.float64)


def box_footprint(center_xy, size_wl, yaw: float) -> np.ndarray:
    """(5, 2) closed outline of a box seen from above: centre (2,), (w, l) [m], heading [rad]."""
    corners = box_corners([center_xy[0], center_xy[1], 0.0], [size_wl[0], size_wl[1], 0.0], yaw)
    return np.concatenate([corners[:4, :2], corners[:1, :2]])


def project_segments(
    points_cam: np.ndarray, edges: np.ndarray, K: np.ndarray, near_m: float = 0.1
) -> np.ndarray:
    """Project 3D segments in a camera frame into pixels, clipped to the part in front of the camera.

    Args:
        points_cam: (P, 3) points in the camera frame (OpenCV axes) [m].
        edges: (E, 2) index pairs into `points_cam`.
        K: (3, 3) intrinsics.
        near_m: segments are clipped to z >= near_m (a segment behind the camera has no image).
    Returns:
        (S, 2, 2) pixel segments (x, y), S <= E.
    """
    out = []
    for i, j in edges:
        a, b = points_cam[i].copy(), points_cam[j].copy()
        if a[2] < near_m and b[2] < near_m:
            continue
        # Cut the segment where it crosses the near plane so that its image stays finite.
        if a[2] < near_m:
            a = a + (b - a) * (near_m - a[2]) / (b[2] - a[2])
        elif b[2] < near_m:
            b = b + (a - b) * (near_m - b[2]) / (a[2] - b[2])
        pa, pb = K @ a, K @ b
        out.append([pa[:2] / pa[2], pb[:2] / pb[2]])
    return np.array(out, dtype=np.float64).reshape(-1, 2, 2)


def segments_in_image(segments: np.ndarray, width: int, height: int) -> np.ndarray:
    """Keep the (S, 2, 2) pixel segments that touch the image (a cheap bounding-box test)."""
    if len(segments) == 0:
        return segments
    lo = segments.min(axis=1)
    hi = segments.max(axis=1)
    keep = (hi[:, 0] >= 0) & (lo[:, 0] < width) & (hi[:, 1] >= 0) & (lo[:, 1] < height)
    return segments[keep]


def project_box(
    corners_global: np.ndarray, T_global_cam: np.ndarray, K: np.ndarray, width: int, height: int
) -> np.ndarray:
    """(8, 3) global box corners -> (S, 2, 2) pixel segments of its wireframe visible in the camera."""
    corners_cam = apply(invert(T_global_cam), corners_global)
    return segments_in_image(project_segments(corners_cam, BOX_EDGES, K), width, height)
