"""Colours shared by recordings and pictures: one per class, one stable colour per track id."""
from __future__ import annotations

import colorsys
import zlib

import numpy as np

# RGB 0-255. Ground truth is drawn in its class colour, predictions in their track's colour.
CLASS_COLORS = {
    "vehicle": (40, 120, 255),
    "pedestrian": (255, 60, 60),
    "other": (255, 170, 0),
}
EGO_COLOR = (20, 20, 20)
LANE_COLOR = (150, 150, 150)
CONNECTOR_COLOR = (190, 190, 190)
CROSSWALK_COLOR = (230, 200, 40)
WALKWAY_COLOR = (120, 180, 120)
GT_FUTURE_COLOR = (0, 190, 0)
HEAD_COLOR = (255, 0, 255)


def class_color(class_name: str) -> tuple[int, int, int]:
    """RGB of a vip3d class ("vehicle", "pedestrian", anything else -> "other")."""
    return CLASS_COLORS.get(class_name, CLASS_COLORS["other"])


def track_color(track_id: str) -> tuple[int, int, int]:
    """RGB of a track, the same for the same id in every frame, run and process.

    The hue walks the golden ratio over a CRC of the id (Python's own hash is salted per process).
    """
    hue = (zlib.crc32(str(track_id).encode()) * 0.6180339887) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


def range_colors(range_m: np.ndarray, max_m: float = 80.0) -> np.ndarray:
    """(N, 3) uint8 RGB of lidar points by range [m]: matplotlib's turbo, near blue to far red."""
    from matplotlib import colormaps

    rgba = colormaps["turbo"](np.clip(np.asarray(range_m, dtype=np.float64) / max_m, 0.0, 1.0))
    return (rgba[:, :3] * 255).astype(np.uint8)
