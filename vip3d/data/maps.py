"""HD-map lanes and crosswalks near the ego as VectorNet polylines (map-expansion JSON).

Lanes and lane connectors are discretised from their ``arcline_path_3`` records (the lane's own
polygon outline when it has none), crosswalks from their ``ped_crossing`` polygon outline, every
``map_resolution_m`` metres. Each polyline is cut into pieces of S vectors (S + 1 points, pieces
share their end points); the P pieces nearest to the ego within the radius are kept, nearest
first, and expressed in the ego frame.

Features per vector (F = 8, ``MAP_FEATURES``):
    x_start, y_start, x_end, y_end  [m, ego frame]
    is_lane, is_lane_connector, is_crosswalk   one-hot of the polyline's kind
    polyline_id   index p of the piece in this frame's (P, S, F) array, as a float (VectorNet's
                  grouping id; the model should not read it as a magnitude)

Arcline paths (the devkit's convention, nuscenes/map_expansion/arcline_path_utils.py):
``start_pose`` (x, y, yaw [rad]), ``shape`` one letter per segment (L: left turn, curvature
+1/radius; R: right turn, -1/radius; S: straight), ``segment_length`` [m] per segment. At arc
length s into a segment of curvature k from pose (x0, y0, h0), the local offset is
(sin(k s)/k, (1 - cos(k s))/k) rotated by h0, and the heading h0 + k s; for k = 0 it is (s, 0).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vip3d.data.geometry import apply_xy, invert
from vip3d.errors import UserError

MAP_FEATURES = ("x_start", "y_start", "x_end", "y_end", "is_lane", "is_lane_connector",
                "is_crosswalk", "polyline_id")
LANE, LANE_CONNECTOR, CROSSWALK = 0, 1, 2
_SIGN = {"L": 1.0, "R": -1.0, "S": 0.0}


def arcline_pose(path: dict, s_m: np.ndarray) -> np.ndarray:
    """Poses (n, 3) = (x, y, yaw) at arc lengths ``s_m`` (n,) along one arcline path (clipped)."""
    shape, lengths, radius = path["shape"], [float(v) for v in path["segment_length"]], float(path["radius"])
    if len(shape) != len(lengths) or any(c not in _SIGN for c in shape):
        raise ValueError(f"arcline shape {shape!r} does not fit segment_length {lengths}")
    s = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, sum(lengths))
    out = np.zeros((len(s), 3))
    x0, y0, h0 = (float(v) for v in path["start_pose"])
    start = 0.0
    for i, (letter, length) in enumerate(zip(shape, lengths)):
        last = i == len(lengths) - 1
        mask = (s >= start) & ((s <= start + length) if last else (s < start + length))
        k = _SIGN[letter] / radius if radius > 0 else 0.0
        for ds, sel in ((s[mask] - start, mask), (np.array([length]), None)):
            if abs(k) < 1e-9:
                dx, dy, dh = ds, np.zeros_like(ds), np.zeros_like(ds)
            else:
                dx, dy, dh = np.sin(k * ds) / k, (1.0 - np.cos(k * ds)) / k, k * ds
            x = x0 + math.cos(h0) * dx - math.sin(h0) * dy
            y = y0 + math.sin(h0) * dx + math.cos(h0) * dy
            if sel is not None:
                out[sel] = np.stack([x, y, h0 + dh], axis=-1)
            else:  # the segment's end pose starts the next segment
                x0, y0, h0 = float(x[0]), float(y[0]), float(h0 + dh[0])
        start += length
    out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return out


def discretize_arcline(path: dict, resolution_m: float) -> np.ndarray:
    """Points (n, 2), evenly spaced by at most ``resolution_m``, both ends included."""
    length = float(sum(path["segment_length"]))
    n = max(int(math.ceil(length / resolution_m)) + 1, 2)
    return arcline_pose(path, np.linspace(0.0, length, n))[:, :2]


def discretize_lane(paths: list[dict], resolution_m: float) -> np.ndarray:
    """Points (n, 2) of a lane made of consecutive arcline paths (shared joints kept once)."""
    parts = [discretize_arcline(p, resolution_m) for p in paths]
    return np.concatenate([parts[0]] + [p[1:] for p in parts[1:]], axis=0)


def densify_ring(ring: np.ndarray, resolution_m: float) -> np.ndarray:
    """A polygon outline (n, 2) closed and resampled every <= ``resolution_m`` along each edge."""
    closed = np.concatenate([ring, ring[:1]], axis=0)
    pts = [closed[:1]]
    for a, b in zip(closed[:-1], closed[1:]):
        n = max(int(math.ceil(np.linalg.norm(b - a) / resolution_m)), 1)
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        pts.append(a + t * (b - a))
    return np.concatenate(pts, axis=0)


@dataclass(frozen=True)
class MapPieces:
    """All polyline pieces of one map, global frame.

    points (C, S + 1, 2) [m], point_valid (C, S + 1) bool (a short last piece is padded),
    kind (C,) int (LANE, LANE_CONNECTOR, CROSSWALK).
    """

    points: np.ndarray
    point_valid: np.ndarray
    kind: np.ndarray


def cut_polyline(points: np.ndarray, vectors: int) -> list[np.ndarray]:
    """Pieces of at most ``vectors`` vectors (``vectors`` + 1 points) sharing their end points."""
    return [points[i:i + vectors + 1] for i in range(0, max(len(points) - 1, 1), vectors)]


def load_map_pieces(path: Path, resolution_m: float, vectors: int) -> MapPieces:
    """Discretise every lane, lane connector and crosswalk of a map-expansion JSON file."""
    if not Path(path).is_file():
        raise UserError(f"HD map {path} is missing (for real nuScenes, install the map expansion "
                        "under maps/expansion/)")
    try:
        m = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"HD map {path} is not valid JSON: {err}") from None
    return map_pieces(m, resolution_m, vectors, str(path))


def map_pieces(m: dict, resolution_m: float, vectors: int, path: str = "(in memory)") -> MapPieces:
    """Discretise every lane, lane connector and crosswalk of a map-expansion dict (``path`` names
    it in errors); what ``load_map_pieces`` does after reading the file."""
    polylines: list[tuple[np.ndarray, int]] = []
    try:
        nodes = {n["token"]: (n["x"], n["y"]) for n in m.get("node", [])}
        polygons = {p["token"]: p for p in m.get("polygon", [])}
        arclines = m.get("arcline_path_3", {})

        def outline(poly_token: str, who: str) -> np.ndarray | None:
            if not poly_token:
                return None
            if poly_token not in polygons:
                raise UserError(f"HD map {path}: {who} points at missing polygon {poly_token!r}")
            ring = [nodes[t] for t in polygons[poly_token]["exterior_node_tokens"]]
            return densify_ring(np.asarray(ring, dtype=np.float64), resolution_m) if len(ring) >= 2 else None

        for layer, kind in (("lane", LANE), ("lane_connector", LANE_CONNECTOR)):
            for rec in m.get(layer, []):
                paths = arclines.get(rec["token"])
                pts = (discretize_lane(paths, resolution_m) if paths
                       else outline(rec.get("polygon_token", ""), f"{layer} {rec['token']}"))
                if pts is not None:
                    polylines.append((pts, kind))
        for rec in m.get("ped_crossing", []):
            pts = outline(rec["polygon_token"], f"ped_crossing {rec['token']}")
            if pts is not None:
                polylines.append((pts, CROSSWALK))
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"HD map {path} does not follow the map-expansion schema: {err!r}") from None
    pieces, kinds = [], []
    for pts, kind in polylines:
        for piece in cut_polyline(pts, vectors):
            pieces.append(piece)
            kinds.append(kind)
    c = len(pieces)
    points, valid = np.zeros((c, vectors + 1, 2)), np.zeros((c, vectors + 1), dtype=bool)
    for i, piece in enumerate(pieces):
        points[i, :len(piece)] = piece
        valid[i, :len(piece)] = True
    return MapPieces(points, valid, np.asarray(kinds, dtype=np.int64))


_CACHE: dict[tuple[str, float, int], MapPieces] = {}


def cached_map_pieces(path: Path, resolution_m: float, vectors: int) -> MapPieces:
    """``load_map_pieces`` once per (file, resolution, S) per process."""
    key = (str(Path(path).resolve()), float(resolution_m), int(vectors))
    if key not in _CACHE:
        _CACHE[key] = load_map_pieces(path, resolution_m, vectors)
    return _CACHE[key]


def polylines_near(pieces: MapPieces, T_global_ego: np.ndarray, radius_m: float,
                   max_polylines: int) -> tuple[np.ndarray, np.ndarray]:
    """The P nearest pieces within ``radius_m`` of the ego, in the ego frame.

    Returns polylines (P, S, F) float32 (F = len(MAP_FEATURES)) and valid (P, S) bool.
    """
    s = pieces.points.shape[1] - 1
    polylines = np.zeros((max_polylines, s, len(MAP_FEATURES)), dtype=np.float32)
    valid = np.zeros((max_polylines, s), dtype=bool)
    if len(pieces.kind) == 0:
        return polylines, valid
    d = np.linalg.norm(pieces.points - T_global_ego[:2, 3], axis=-1)  # (C, S + 1)
    d_min = np.where(pieces.point_valid, d, np.inf).min(axis=1)
    near = np.flatnonzero(d_min <= radius_m)
    near = near[np.argsort(d_min[near], kind="stable")][:max_polylines]
    # Map points lie on the ground: put them at the ego's height before the rigid transform.
    pts = apply_xy(invert(T_global_ego), pieces.points[near], z=float(T_global_ego[2, 3]))
    vec_valid = pieces.point_valid[near, 1:]
    n = len(near)
    polylines[:n, :, 0:2] = pts[:, :-1]
    polylines[:n, :, 2:4] = pts[:, 1:]
    polylines[np.arange(n), :, 4 + pieces.kind[near]] = 1.0  # one-hot of the kind, every vector
    polylines[:n, :, 7] = np.arange(n, dtype=np.float32)[:, None]
    polylines[:n] *= vec_valid[..., None]
    valid[:n] = vec_valid
    return polylines, valid
