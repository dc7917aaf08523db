"""The semantic-prior mask rasterised from the HD map: a hand-computed rectangle, and a town's mask
against shapely on the same polygons."""
import io

import numpy as np
import shapely
from PIL import Image

from simscenes.hdmap import town_to_hd_map
from simscenes.town import build_town
from simscenes.writer.map_mask import MARGIN_M, semantic_prior_mask


def _pixels(raster) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(raster.png)))


def _rectangle_map(x0, y0, x1, y1) -> dict:
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return {"node": [{"token": f"n{i}", "x": x, "y": y} for i, (x, y) in enumerate(corners)],
            "polygon": [{"token": "p0", "exterior_node_tokens": ["n0", "n1", "n2", "n3"], "holes": []}],
            "drivable_area": [{"token": "d0", "polygon_tokens": ["p0"]}], "walkway": []}


def test_a_rectangle_by_hand():
    """10 x 4 m about the origin: corner (-65, -62), 1300 x 1240 px; columns 600..700 and rows 600..640
    have their centres (x0 + 0.1 i, y0 + 0.1 (H - j)) on the rectangle, edges included."""
    raster = semantic_prior_mask(_rectangle_map(-5.0, -2.0, 5.0, 2.0))
    assert MARGIN_M == 60.0 and raster.origin_xy_m == (-65.0, -62.0) and raster.size_px == (1300, 1240)
    px = _pixels(raster)
    assert px.shape == (1240, 1300) and px.dtype == np.uint8
    rows, cols = np.nonzero(px == 255)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (600, 640, 600, 700)
    assert len(rows) == 41 * 101 and set(np.unique(px)) == {0, 255}


def test_a_town_mask_is_its_drivable_area_and_walkways():
    town = build_town("tjunction", 3, "simtown-tjunction-0")
    hd_map = town_to_hd_map(town)
    raster = semantic_prior_mask(hd_map)
    px = _pixels(raster) == 255
    nodes = {n["token"]: (n["x"], n["y"]) for n in hd_map["node"]}
    polys = {p["token"]: shapely.Polygon([nodes[t] for t in p["exterior_node_tokens"]]) for p in hd_map["polygon"]}
    surface = shapely.union_all([polys[t] for r in hd_map["drivable_area"] for t in r["polygon_tokens"]]
                                + [polys[r["polygon_token"]] for r in hd_map["walkway"]])
    assert abs(px.sum() * 0.01 - surface.area) / surface.area < 0.01  # 0.1 m pixels: 0.01 m^2 each
    # Pixel centres clearly inside (outside) the surface are foreground (background).
    x0, y0 = raster.origin_xy_m
    h = px.shape[0]
    rng = np.random.default_rng(0)
    j, i = rng.integers(0, h, 20000), rng.integers(0, px.shape[1], 20000)
    centres = np.column_stack([x0 + 0.1 * i, y0 + 0.1 * (h - j)])
    inside = shapely.contains_xy(surface, centres[:, 0], centres[:, 1])
    far = shapely.distance(surface.boundary, shapely.points(centres)) > 0.15
    assert inside[far].sum() > 500 and (~inside[far]).sum() > 5000
    assert np.array_equal(px[j, i][far], inside[far])
