"""The town's static geometry as one flat-shaded, vertex-coloured triangle soup.

Everything static (ground, asphalt, markings, zebra stripes, kerbs, buildings, trees) is merged
into a single mesh, because pyrender's cost is per draw call, not per triangle. Layers are
separated in height, not by depth offsets: ground at -0.02 m, asphalt at 0, paint at +0.01 m,
sidewalks raised to +0.15 m. With a 24-bit depth buffer, znear 0.1 m and 200 m range, 1 cm is
resolved out to ~80 m.
"""
from __future__ import annotations

import numpy as np
import shapely
import trimesh
from shapely.geometry import Polygon

from renderers.assets import SoupBuilder, TriangleSoup, box
from renderers.types import StaticWorld

GROUND_Z, ROAD_Z, PAINT_Z, KERB_H = -0.02, 0.0, 0.01, 0.15
GRASS = (0.16, 0.3, 0.1)
ASPHALT = (0.09, 0.09, 0.1)
CONCRETE = (0.45, 0.44, 0.42)
PAINT = {"white": (0.9, 0.9, 0.88), "yellow": (0.85, 0.6, 0.05)}
DASH_M, GAP_M = 3.0, 6.0  # dashed lane dividers: 3 m paint, 6 m gap
STRIPE_M = 0.5  # zebra stripe and gap width [m]


def _flat_polygon(points: np.ndarray, z: float, what: str) -> trimesh.Trimesh:
    """Triangulate a simple (possibly concave) polygon at height z, facing up."""
    poly = Polygon(np.asarray(points, dtype=float))
    if not poly.is_valid or poly.area <= 0:
        raise ValueError(f"{what}: polygon is not a valid simple polygon with positive area")
    tris = shapely.constrained_delaunay_triangles(poly)
    verts, faces = [], []
    for i, tri in enumerate(tris.geoms):
        xy = np.asarray(tri.exterior.coords)[:3]
        (ax, ay), (bx, by) = xy[1] - xy[0], xy[2] - xy[0]
        if ax * by - ay * bx < 0:  # counter-clockwise = normal up
            xy = xy[::-1]
        verts.extend([[x, y, z] for x, y in xy])
        faces.append([3 * i, 3 * i + 1, 3 * i + 2])
    return trimesh.Trimesh(np.array(verts), np.array(faces), process=False)


def _strip(points: np.ndarray, width: float, z: float) -> trimesh.Trimesh:
    """A flat ribbon of `width` along a polyline (one quad per segment)."""
    verts, faces = [], []
    for a, b in zip(points[:-1], points[1:]):
        d = b - a
        n = np.linalg.norm(d)
        if n < 1e-6:
            continue
        off = np.array([-d[1], d[0]]) / n * width / 2
        k = len(verts)
        verts += [[*(a - off), z], [*(b - off), z], [*(b + off), z], [*(a + off), z]]
        faces += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
    return trimesh.Trimesh(np.array(verts).reshape(-1, 3), np.array(faces).reshape(-1, 3), process=False)


def _dashes(points: np.ndarray) -> list[np.ndarray]:
    """Split a polyline into dash polylines of DASH_M separated by GAP_M (by arc length)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    out = []
    start = 0.0
    while start < s[-1]:
        end = min(start + DASH_M, s[-1])
        ts = np.concatenate([[start], s[(s > start) & (s < end)], [end]])
        out.append(np.stack([np.interp(ts, s, points[:, 0]), np.interp(ts, s, points[:, 1])], axis=1))
        start += DASH_M + GAP_M
    return out


def _zebra(rect: np.ndarray) -> list[np.ndarray]:
    """Stripes parallel to the rectangle's first edge (0 -> 1), repeated along the second edge."""
    p0, p1, p2 = rect[0], rect[1], rect[2]
    across = p2 - p1
    width = np.linalg.norm(across)
    u = across / max(width, 1e-9)
    stripes = []
    k = 0.0
    while k + STRIPE_M <= width + 1e-9:
        a, b = k * u, (k + STRIPE_M) * u
        stripes.append(np.array([p0 + a, p1 + a, p1 + b, p0 + b]))
        k += 2 * STRIPE_M
    return stripes


def static_world_soup(world: StaticWorld) -> TriangleSoup:
    """Merge all static geometry of `world` into one triangle soup (global frame)."""
    b = SoupBuilder()
    x0, y0, x1, y1 = world.ground_extent
    b.add(_flat_polygon(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]), GROUND_Z, "ground"), GRASS)
    for i, poly in enumerate(world.road_polygons):
        b.add(_flat_polygon(poly, ROAD_Z, f"road polygon {i}"), ASPHALT)
    for i, poly in enumerate(world.sidewalk_polygons):
        p = Polygon(np.asarray(poly, dtype=float))
        if not p.is_valid or p.area <= 0:
            raise ValueError(f"sidewalk polygon {i}: not a valid simple polygon with positive area")
        b.add(_extrude(p, KERB_H), CONCRETE)
    for m in world.lane_markings:
        pts = np.asarray(m.points, dtype=float)
        color = PAINT.get(m.color, PAINT["white"])
        for piece in (_dashes(pts) if m.dashed else [pts]):
            if len(piece) >= 2:
                b.add(_strip(piece, m.width_m, PAINT_Z), color)
    for i, rect in enumerate(world.crosswalks):
        for stripe in _zebra(np.asarray(rect, dtype=float)):
            b.add(_flat_polygon(stripe, PAINT_Z, f"crosswalk {i}"), PAINT["white"])
    for bld in world.buildings:
        m = box(-bld.size_lw[0] / 2, bld.size_lw[0] / 2, -bld.size_lw[1] / 2, bld.size_lw[1] / 2, 0.0, bld.height)
        T = trimesh.transformations.rotation_matrix(bld.yaw, [0, 0, 1])
        T[:2, 3] = bld.center
        m.apply_transform(T)
        b.add(m, bld.color)
    for x, y, height in np.asarray(world.trees, dtype=float).reshape(-1, 3):
        trunk = trimesh.creation.cylinder(radius=0.15, height=0.4 * height, sections=6)
        trunk.apply_translation([x, y, 0.2 * height])
        b.add(trunk, (0.3, 0.2, 0.1))
        crown = trimesh.creation.icosphere(subdivisions=1, radius=0.3 * height)
        crown.apply_translation([x, y, 0.65 * height])
        b.add(crown, (0.1, 0.35, 0.1))
    return b.build()


def _extrude(poly: Polygon, height: float) -> trimesh.Trimesh:
    """A prism over `poly` from z = 0 to `height`: top face plus vertical side walls (no bottom)."""
    top = _flat_polygon(np.asarray(poly.exterior.coords)[:-1], height, "sidewalk")
    ring = np.asarray(shapely.geometry.polygon.orient(poly, 1.0).exterior.coords)
    verts, faces = [], []
    for a, c in zip(ring[:-1], ring[1:]):
        k = len(verts)
        verts += [[*a, 0.0], [*c, 0.0], [*c, height], [*a, height]]
        faces += [[k, k + 1, k + 2], [k, k + 2, k + 3]]  # counter-clockwise ring: outward normals
    walls = trimesh.Trimesh(np.array(verts), np.array(faces), process=False)
    return trimesh.util.concatenate([top, walls])
