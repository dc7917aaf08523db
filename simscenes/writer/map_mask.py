"""A town's semantic-prior map mask (`maps/<token>.png`), rasterised from its HD map.

nuScenes' masks, as `nuscenes.utils.map_mask.MapMask` reads them: an 8-bit PNG at 0.1 m per pixel,
255 on the drivable surface and the sidewalks, 0 elsewhere, row 0 at the north edge, and a global
point (x, y) at pixel (round((x - x0) / r), round(H - (y - y0) / r)) with the raster's bottom-left
corner (x0, y0) at the global origin. SimScenes' towns are centred on the origin (their coordinates
are negative), so here (x0, y0) is the corner of the town's extent less a margin, and the map record
carries it as `simscenes_mask_origin_m`; `simscenes.export.devkit_compat.attach_map_masks` gives the
devkit's masks that origin. A pixel is foreground when its centre, global
(x0 + i r, y0 + (H - j) r) for column i and row j, lies in a drivable_area or walkway polygon (PIL's
polygon fill: to within a pixel at the edges).
"""
from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw

RESOLUTION_M = 0.1  # [m per pixel]: the devkit's native resolution (MapMask reads at 0.1)
# [m] around the town: the devkit's ego-centric underlay crops 40 m * sqrt(2) about the ego.
MARGIN_M = 60.0
FOREGROUND, BACKGROUND = 255, 0  # MapMask.foreground / .background


@dataclass(frozen=True)
class MaskRaster:
    """A rasterised mask: PNG bytes, the global (x, y) of its bottom-left corner [m], (W, H) [px]."""

    png: bytes
    origin_xy_m: tuple[float, float]
    size_px: tuple[int, int]


def _polygons(hd_map: dict) -> list[tuple[np.ndarray, list[np.ndarray]]]:
    """Exterior (N, 2) and holes of every drivable_area and walkway polygon [m]."""
    nodes = {n["token"]: (n["x"], n["y"]) for n in hd_map.get("node", [])}
    polygons = {p["token"]: p for p in hd_map.get("polygon", [])}
    tokens = [t for rec in hd_map.get("drivable_area", []) for t in rec["polygon_tokens"]]
    tokens += [rec["polygon_token"] for rec in hd_map.get("walkway", [])]
    out = []
    for tok in tokens:
        poly = polygons[tok]
        exterior = np.array([nodes[n] for n in poly["exterior_node_tokens"]], dtype=np.float64)
        holes = [np.array([nodes[n] for n in h["node_tokens"]], dtype=np.float64) for h in poly.get("holes", [])]
        out.append((exterior, holes))
    return out


def semantic_prior_mask(hd_map: dict) -> MaskRaster:
    """The mask of a map-expansion dict: its drivable area and walkways, whole-metre origin."""
    polys = _polygons(hd_map)
    if polys:
        pts = np.concatenate([ext for ext, _ in polys])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
    else:  # a map without surfaces: an empty raster about the origin
        lo = hi = np.zeros(2)
    x0, y0 = math.floor(lo[0] - MARGIN_M), math.floor(lo[1] - MARGIN_M)
    width = math.ceil(round((hi[0] + MARGIN_M - x0) / RESOLUTION_M, 6))
    height = math.ceil(round((hi[1] + MARGIN_M - y0) / RESOLUTION_M, 6))
    img = Image.new("L", (width, height), BACKGROUND)
    draw = ImageDraw.Draw(img)

    def to_px(xy: np.ndarray) -> list[tuple[float, float]]:
        # PIL's pixel (i, j) is centred on the integer point (i, j), as the devkit rounds.
        return [((x - x0) / RESOLUTION_M, height - (y - y0) / RESOLUTION_M) for x, y in xy]

    for exterior, holes in polys:
        draw.polygon(to_px(exterior), fill=FOREGROUND)
        for hole in holes:
            draw.polygon(to_px(hole), fill=BACKGROUND)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=False)
    return MaskRaster(buf.getvalue(), (float(x0), float(y0)), (width, height))
