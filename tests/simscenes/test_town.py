"""Towns: right-hand traffic in the global frame, turn handedness, geometry kept off the road, determinism."""
import numpy as np
import pytest
import shapely

from simscenes.config import DEFAULT
from simscenes.scene import town_for_scene
from simscenes.town import build_town
from simscenes.town.base import Frame2D, heading_change

KINDS = ("intersection", "tjunction", "roundabout", "arterial")


@pytest.fixture(scope="module", params=KINDS)
def town(request):
    return build_town(request.param, 5)


def test_frame_rotation_is_counter_clockwise():
    f = Frame2D(np.pi / 2)
    np.testing.assert_allclose(f.p([1.0, 0.0]), [0.0, 1.0], atol=1e-12)


def test_highway_env_lateral_is_left_in_the_global_frame():
    from highway_env.road.lane import StraightLane
    lane = StraightLane((0.0, 0.0), (10.0, 0.0))
    # highway-env's views draw y downwards; in our y-up frame its positive lateral is the left (north)
    np.testing.assert_allclose(lane.position(5.0, 2.0), [5.0, 2.0])


def test_vehicles_drive_on_the_right(town):
    # every non-junction lane keeps the road's centre line on its left: for the junction towns the
    # line through the junction centre along the lane, for the arterial its axis
    for info in town.lanes.values():
        if info.role == "junction":
            continue
        p0, p1 = info.lane.position(0.0, 0.0), info.lane.position(info.length, 0.0)
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        left = np.array([-d[1], d[0]])
        offset = float((np.zeros(2) - p0) @ left)  # where the centre (origin) lies, to our left
        assert offset > 0, (info.key, offset)
        if town.kind != "roundabout":  # lane i sits (i + 1/2) lane widths right of the centre line
            assert offset == pytest.approx(info.width * (info.key[2] + 0.5), abs=1e-6)


def test_turn_handedness(town):
    turns = [r for r in town.routes if r.intent in ("left", "right")]
    if town.kind == "arterial":
        assert turns == []
        pytest.skip("the arterial has no turning routes (its lane changes are MOBIL's, not routes)")
    assert {r.intent for r in turns} == {"left", "right"}, "both turns must be checked"
    for r in turns:  # the whole route's heading change: the roundabout's exits too
        d = heading_change(town.lanes, r.lanes)
        if r.intent == "right":
            assert d < -np.radians(45)
        else:
            assert d > np.radians(45)
    if town.kind == "roundabout":
        return  # its first junction lane is the entry, a right curve whatever the exit
    # inside junction lanes a right turn has a negative yaw rate along the lane
    for r in turns:
        k = next(k for k in r.lanes if town.lanes[k].role == "junction")
        lane = town.lanes[k].lane
        rate = (lane.heading_at(lane.length) - lane.heading_at(0.0)) / lane.length
        assert np.sign(rate) == (-1 if r.intent == "right" else 1)


def test_roundabout_circulates_counter_clockwise():
    t = build_town("roundabout", 5)
    ring = [i for k, i in t.lanes.items() if k[0].startswith("r") and k[1].startswith("r")]
    assert ring
    for info in ring:
        assert info.lane.direction == 1  # phase increasing: counter-clockwise, left-turning
        assert info.lane.heading_at(info.length) > info.lane.heading_at(0.0)


def test_scenery_off_the_road(town):
    road = shapely.union_all([shapely.Polygon(p) for p in town.road_polygons])
    walk = shapely.union_all([shapely.Polygon(p).buffer(0) for p in town.sidewalk_polygons])
    for b in town.buildings:
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        hl, hw = b.size_lw[0] / 2, b.size_lw[1] / 2
        corners = [b.center + np.array([c, s]) * x * hl + np.array([-s, c]) * y * hw
                   for x, y in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
        assert not shapely.Polygon(corners).intersects(road.union(walk))
    for x, y, _h in town.trees:
        assert not road.contains(shapely.Point(x, y))
    # parking slots lie on the road but off every lane centre by more than half a lane
    for spot in town.parking:
        d = min(abs(info.lane.local_coordinates(spot.center)[1]) for info in town.lanes.values()
                if 0 <= info.lane.local_coordinates(spot.center)[0] <= info.length)
        assert d > 2.5


def test_crosswalks_and_sidewalks(town):
    assert len(town.crosswalks) >= 2
    sw = town.static_world()
    assert len(sw.crosswalks) == len(town.crosswalks) and all(c.shape == (4, 2) for c in sw.crosswalks)
    assert len(sw.sidewalk_polygons) >= 2
    # every route towards a junction crosses the crosswalk before it
    for r in town.routes:
        if r.stop_s is not None:
            assert r.crosswalks and r.crosswalks[0][0] > r.stop_s


def test_build_is_deterministic():
    a, b = build_town("roundabout", 9), build_town("roundabout", 9)
    assert list(a.lanes) == list(b.lanes)
    for k in a.lanes:
        np.testing.assert_array_equal(a.lanes[k].sample()[0], b.lanes[k].sample()[0])
    assert build_town("roundabout", 10).lanes[next(iter(a.lanes))].length != a.lanes[next(iter(a.lanes))].length


def test_town_for_scene_cycles_kinds():
    names = [town_for_scene(DEFAULT, 3, i).name for i in range(8)]
    assert names[:4] == ["simtown-intersection-0", "simtown-tjunction-0", "simtown-roundabout-0",
                         "simtown-arterial-0"]
    assert names[4] == "simtown-intersection-1"
    assert town_for_scene(DEFAULT, 3, 0).seed == town_for_scene(DEFAULT, 3, 8).seed
