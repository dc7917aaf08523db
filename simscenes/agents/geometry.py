"""Oriented-box geometry: corners and the separating-axis overlap test."""
from __future__ import annotations

import numpy as np


def box_corners(centre: np.ndarray, size_wl: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 2) corners of a box of (width, length) at `centre` with heading `yaw`."""
    c, s = np.cos(yaw), np.sin(yaw)
    fwd, left = np.array([c, s]), np.array([-s, c])
    hl, hw = size_wl[1] / 2, size_wl[0] / 2
    return np.array([centre + fwd * hl + left * hw, centre - fwd * hl + left * hw,
                     centre - fwd * hl - left * hw, centre + fwd * hl - left * hw])


def _separated(a: np.ndarray, b: np.ndarray) -> bool:
    for poly in (a, b):
        for i in range(2):
            edge = poly[i + 1] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return True
    return False


def boxes_overlap(centres: np.ndarray, sizes_wl: np.ndarray, yaws: np.ndarray) -> list[tuple[int, int]]:
    """Index pairs (i < j) of boxes whose interiors intersect.

    centres: (N, 2); sizes_wl: (N, 2) width, length; yaws: (N,).
    """
    n = len(centres)
    if n < 2:
        return []
    radius = 0.5 * np.hypot(sizes_wl[:, 0], sizes_wl[:, 1])
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    cand = np.argwhere(np.triu(d < radius[:, None] + radius[None], k=1))
    corners = {}
    out = []
    for i, j in cand.tolist():
        for k in (i, j):
            if k not in corners:
                corners[k] = box_corners(centres[k], sizes_wl[k], float(yaws[k]))
        if not _separated(corners[i], corners[j]):
            out.append((i, j))
    return out


def overlaps_any(centre: np.ndarray, size_wl: np.ndarray, yaw: float, centres: np.ndarray, sizes_wl: np.ndarray,
                 yaws: np.ndarray) -> bool:
    """Whether one box's interior intersects any of N others (centres (N, 2), sizes_wl (N, 2), yaws (N,))."""
    if len(centres) == 0:
        return False
    reach = 0.5 * np.hypot(sizes_wl[:, 0], sizes_wl[:, 1]) + 0.5 * float(np.hypot(*size_wl))
    near = np.flatnonzero(np.hypot(*(np.asarray(centres) - centre).T) < reach)
    mine = box_corners(centre, size_wl, yaw)
    return any(not _separated(mine, box_corners(centres[i], sizes_wl[i], float(yaws[i]))) for i in near)
