"""Map polylines: arcline discretisation by hand, pieces near the ego, ego frame, features."""
import json
import math

import numpy as np
import pytest
from fake_nuscenes import MAP_CURVE, MAP_STRAIGHT

from vip3d.data.maps import (CROSSWALK, LANE, LANE_CONNECTOR, MAP_FEATURES, cached_map_pieces,
                             discretize_arcline, discretize_lane, load_map_pieces, polylines_near)


def _ego(x, y, yaw):
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = [x, y]
    return T


def test_straight_arcline():
    path = {"start_pose": [1.0, 2.0, 0.5], "shape": "S", "radius": 5.0, "segment_length": [4.0]}
    k = np.arange(5.0)[:, None]
    np.testing.assert_allclose(discretize_arcline(path, 1.0),
                               np.hstack([1 + k * math.cos(0.5), 2 + k * math.sin(0.5)]), atol=1e-12)
    # The devkit's straight lanes are "LSR" with zero-length arcs.
    lsr = {"start_pose": [0.0, 0.0, 0.0], "shape": "LSR", "radius": 999.0, "segment_length": [0.0, 3.0, 0.0]}
    np.testing.assert_allclose(discretize_arcline(lsr, 1.0), [[0, 0], [1, 0], [2, 0], [3, 0]], atol=1e-12)


def test_curved_arclines_quarter_circles():
    r = 10.0
    left = {"start_pose": [0.0, 0.0, 0.0], "shape": "L", "radius": r, "segment_length": [r * math.pi / 2]}
    # 15.7 m at <= 7.9 m spacing -> 3 points at 0, 45 and 90 degrees: (r sin a, r (1 - cos a)).
    s2 = math.sqrt(0.5)
    np.testing.assert_allclose(discretize_arcline(left, 7.9), [[0, 0], [r * s2, r * (1 - s2)], [r, r]], atol=1e-9)
    right = dict(left, shape="R", start_pose=[5.0, 0.0, math.pi / 2])  # heading north, turning east
    np.testing.assert_allclose(discretize_arcline(right, 7.9), [[5, 0], [5 + r * (1 - s2), r * s2], [5 + r, r]], atol=1e-9)
    # Quarter left, then 2 m straight (heading north at (10, 10)): the lane joint is kept once.
    lane = discretize_lane([left, {"start_pose": [r, r, math.pi / 2], "shape": "S", "radius": 1.0,
                                   "segment_length": [2.0]}], 7.9)
    np.testing.assert_allclose(lane[-2:], [[r, r], [r, r + 2]], atol=1e-9)
    assert len(lane) == 4


def test_matches_devkit_discretisation():
    au = pytest.importorskip("nuscenes.map_expansion.arcline_path_utils",
                             reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
    for path in (MAP_STRAIGHT, MAP_CURVE, {"start_pose": [3.0, -2.0, 2.0], "shape": "RLR", "radius": 7.0,
                                           "segment_length": [4.0, 6.0, 3.0]}):
        ours = discretize_arcline(path, 0.5)
        theirs = np.asarray(au.discretize(path, 0.5))[:, :2]
        np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_pieces_and_polylines_near_the_ego(fake_root):
    pieces = load_map_pieces(fake_root / "maps/expansion/fake-town.json", 1.0, 10)
    # Straight lane 80 m -> 8 pieces of 10 vectors; curve 15.7 m -> 17 points -> 10 + 6 vectors;
    # crosswalk outline 4 + 10 + 4 + 10 = 28 m -> 3 pieces (10, 10, 8 vectors).
    assert pieces.kind.tolist() == [LANE] * 8 + [LANE_CONNECTOR] * 2 + [CROSSWALK] * 3
    assert pieces.point_valid.sum(axis=1).tolist() == [11] * 9 + [7, 11, 11, 9]
    polylines, valid = polylines_near(pieces, _ego(600.0, 1200.0, 0.0), radius_m=50.0, max_polylines=12)
    assert polylines.shape == (12, 10, len(MAP_FEATURES)) and len(MAP_FEATURES) == 8
    # Lane pieces from x = 590..650 (min distance <= 50 m) and the 3 crosswalk pieces; not the curve.
    assert valid.any(axis=1).tolist() == [True] * 10 + [False] * 2
    np.testing.assert_allclose(polylines[0, 0], [-10, 0, -9, 0, 1, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(polylines[1, 9], [9, 0, 10, 0, 1, 0, 0, 1], atol=1e-9)
    cross = polylines[valid.any(axis=1)][:, 0, 4:7]
    assert (cross[:, 2] == 1).sum() == 3 and (cross[:, 0] == 1).sum() == 7
    assert not polylines[~valid].any()
    # Ego at (600, 1200) heading north: the lane point (610, 1200) is 10 m to the ego's right.
    pl, ok = polylines_near(pieces, _ego(600.0, 1200.0, math.pi / 2), 50.0, 12)
    np.testing.assert_allclose(pl[1, 9, 2:4], [0, -10], atol=1e-9)
    # Tight budget: nearest first.
    pl, ok = polylines_near(pieces, _ego(622.0, 1207.0, 0.0), 50.0, 2)
    assert (pl[:, 0, 6] == 1).all()  # 2 m from the crosswalk, 7 m from the lane


def test_lane_without_arcline_uses_its_polygon_and_cache(tmp_path):
    m = {"node": [{"token": f"n{i}", "x": x, "y": y} for i, (x, y) in enumerate([(0, 0), (4, 0), (4, 2)])],
         "polygon": [{"token": "p", "exterior_node_tokens": ["n0", "n1", "n2"], "holes": []}],
         "lane": [{"token": "l", "polygon_token": "p"}], "lane_connector": [], "ped_crossing": [],
         "arcline_path_3": {}}
    path = tmp_path / "m.json"
    path.write_text(json.dumps(m))
    pieces = load_map_pieces(path, 2.0, 20)
    pts = pieces.points[0][pieces.point_valid[0]]
    np.testing.assert_allclose(pts[:4], [[0, 0], [2, 0], [4, 0], [4, 2]])
    np.testing.assert_allclose(pts[-1], [0, 0])  # closed outline
    assert cached_map_pieces(path, 2.0, 20) is cached_map_pieces(path, 2.0, 20)
