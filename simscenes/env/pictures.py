"""render() frames: the six cameras as a 2 x 3 mosaic, or a bird's-eye view drawn with PIL."""
from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from simscenes.agents.geometry import box_corners
from simscenes.env.observation import CLASS_OF_KIND

# nuScenes' layout: FRONT_LEFT, FRONT, FRONT_RIGHT over BACK_LEFT, BACK, BACK_RIGHT
GRID = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT")
CLASS_RGB = {0: (40, 90, 220), 1: (220, 50, 50), 2: (255, 140, 0)}
EGO_RGB = (30, 170, 60)


def mosaic(images: list[np.ndarray], names: tuple[str, ...]) -> np.ndarray:
    """(2 H, 3 W, 3) uint8 of six (H, W, 3) images given in `names` order."""
    by_name = dict(zip(names, images))
    rows = [np.concatenate([by_name[n] for n in GRID[i:i + 3]], axis=1) for i in (0, 3)]
    return np.concatenate(rows, axis=0)


def birdseye(town, static_world, agents, ego, size_px: int, range_m: float) -> np.ndarray:
    """(size_px, size_px, 3) uint8 top view of +-range_m around the ego, ego heading up.

    Pixel (col, row) of ego-frame point (x forward, y left): col = (range - y) / (2 range) * size,
    row = (range - x) / (2 range) * size. Road grey, sidewalks beige, crosswalks white, boxes by class, the ego green.
    """
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    R = np.array([[c, -s], [s, c]])
    px = size_px / (2 * range_m)

    def to_px(xy):
        e = (np.asarray(xy, dtype=float) - ego.xy) @ R  # ego-centred, heading along +x
        return [(float((range_m - y) * px), float((range_m - x) * px)) for x, y in e]

    img = Image.new("RGB", (size_px, size_px), (200, 215, 190))
    draw = ImageDraw.Draw(img)
    for poly in static_world.road_polygons:
        draw.polygon(to_px(poly), fill=(150, 150, 150))
    for poly in static_world.sidewalk_polygons:
        draw.polygon(to_px(poly), fill=(185, 180, 170))
    for poly in static_world.crosswalks:
        draw.polygon(to_px(poly), fill=(235, 235, 235))
    for a in agents:
        corners = box_corners(np.asarray(a.translation[:2], dtype=float), np.asarray(a.size_wlh[:2]), a.yaw)
        rgb = CLASS_RGB[CLASS_OF_KIND[a.kind]]
        draw.polygon(to_px(corners), fill=rgb)
        if a.cue.indicator_lit or a.cue.brake:  # a dot at the rear: amber = indicator, red = brake
            rear = np.asarray(a.translation[:2]) - 0.5 * a.size_wlh[1] * np.array([np.cos(a.yaw), np.sin(a.yaw)])
            (u, v), = to_px(rear[None])
            draw.ellipse((u - 2, v - 2, u + 2, v + 2), fill=(255, 190, 0) if a.cue.indicator_lit else (255, 0, 0))
    draw.polygon(to_px(box_corners(ego.xy, np.array([ego.width, ego.length]), ego.heading)), fill=EGO_RGB)
    return np.asarray(img)
