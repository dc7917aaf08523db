"""Agent behaviour: IDM, the approach speed profile, junction reservations, lane changes, kerb paths."""
import numpy as np
import pytest

from renderers.types import AgentKind
from simscenes.agents.junction import JunctionManager, size_class
from simscenes.agents.lane_change import mobil_safe
from simscenes.agents.pedestrians import kerb_path
from simscenes.agents.vehicles import Vehicle, desired_speed, idm_accel
from simscenes.town import build_town
from simscenes.town.base import Crosswalk


def _veh(route, s, v, intent="straight", iid=1, v0=10.0):
    return Vehicle(iid=iid, kind=AgentKind.CAR, size_wlh=np.array([1.8, 4.5, 1.5]), color=(1, 0, 0), route=route,
                   s=s, v=v, v0=v0, v_junction=4.5, intent=intent)


def test_idm_free_road_and_follow():
    assert idm_accel(0.0, 10.0, np.inf, 0.0) == pytest.approx(3.0)  # a_max from standstill
    assert idm_accel(10.0, 10.0, np.inf, 0.0) == pytest.approx(0.0)  # at desired speed
    # v=10, v0=20, gap 30 m behind a car at 10 m/s: s* = 2.5 + 10*1.2 = 14.5
    assert idm_accel(10.0, 20.0, 30.0, 10.0) == pytest.approx(3.0 * (1 - 0.5 ** 4 - (14.5 / 30.0) ** 2))


def test_approach_speed_does_not_depend_on_intent():
    town = build_town("intersection", 4)
    entry = town.entry_lanes[0]
    routes = {r.intent: r for r in town.routes_from(entry)}
    assert len(routes) >= 2
    for s in (20.0, 60.0, routes["straight"].stop_s - 3.0, routes["straight"].stop_s + 1.0):
        speeds = {i: desired_speed(_veh(r, s, 5.0, intent=i)) for i, r in routes.items()}
        assert len(set(speeds.values())) == 1, (s, speeds)
    # 10 m before the stop line (front), everyone wants sqrt(4.5^2 + 2 * 1.2 * 10) m/s
    r = routes["straight"]
    v = _veh(r, r.stop_s - 10.0 - 2.25, 5.0)
    assert desired_speed(v) == pytest.approx(np.sqrt(4.5 ** 2 + 24.0))


def test_junction_reservation_crossing_paths():
    town = build_town("intersection", 4)
    # straight from arm 0 and straight from arm 1 cross in the box
    r0 = next(r for r in town.routes if r.lanes[0][0] == "o0" and r.intent == "straight")
    r1 = next(r for r in town.routes if r.lanes[0][0] == "o1" and r.intent == "straight")
    jm = JunctionManager()
    s0, s1 = r0.stop_s - 2.25, r1.stop_s - 2.25
    jm.request(1, 0.0, r0, 1.8, 4.5, 10.0)
    jm.request(2, 0.1, r1, 1.8, 4.5, 10.0)
    pos, spd = {1: s0, 2: s1}, {1: 0.0, 2: 0.0}
    assert jm.grant(pos, spd, {1, 2}) == [1]  # first come, first served; 2 conflicts
    assert jm.grant(pos, spd, {1, 2}) == []
    # once vehicle 1 has left the box, its cells are released and 2 may go
    pos[1] = r0.junction_span[1] + 10.0
    jm.update_positions(pos)
    assert jm.grant(pos, spd, {1, 2}) == [2]


def test_junction_opposite_straights_do_not_conflict():
    town = build_town("intersection", 4)
    r0 = next(r for r in town.routes if r.lanes[0][0] == "o0" and r.intent == "straight")
    r2 = next(r for r in town.routes if r.lanes[0][0] == "o2" and r.intent == "straight")
    jm = JunctionManager()
    jm.request(1, 0.0, r0, 1.8, 4.5, 10.0)
    jm.request(2, 0.0, r2, 1.8, 4.5, 10.0)
    assert jm.grant({1: r0.stop_s - 2.25, 2: r2.stop_s - 2.25}, {1: 0.0, 2: 0.0}, {1, 2}) == [1, 2]


def test_size_class_rounds_up():
    assert size_class(1.81, 4.51) == (1.9, 5.0)
    assert size_class(1.8, 4.5) == (1.8, 4.5)


def test_mobil_safety_rejects_cutting_in():
    town = build_town("arterial", 2)
    r0 = next(r for r in town.routes if r.lanes[0] == ("aW", "aE", 0))
    r1 = next(r for r in town.routes if r.lanes[0] == ("aW", "aE", 1))
    me = _veh(r1, 100.0, 10.0, "lane_change_left", 1)
    follower = _veh(r0, 94.0, 12.0, iid=2)  # 1.5 m bumper gap behind, faster: unsafe
    assert not mobil_safe(me, [me, follower], r0)
    far = _veh(r0, 50.0, 10.0, iid=3)
    assert mobil_safe(me, [me, far], r0)


def test_kerb_path_geometry():
    cw = Crosswalk(polygon=np.zeros((4, 2)), centre=np.array([0.0, 0.0]), across=np.array([0.0, 1.0]),
                   along=np.array([1.0, 0.0]), half_length=5.0, width=4.0, sidewalk_width=3.0,
                   traffic_from=np.array([[-1.0, 0.0], [1.0, 0.0]]))
    path, spot, face, traffic = kerb_path(cw, 0, 6.0, 10.0)
    # side 0 is at -y; its line is +w/4 = +1 m along; the spot is 0.5 m onto the sidewalk
    np.testing.assert_allclose(path, [[7.0, -6.3], [1.0, -6.3], [1.0, -5.5], [1.0, 5.5], [1.0, 7.5], [11.0, 7.5]])
    assert spot == 2
    assert face == pytest.approx(np.pi / 2)  # facing across, to the north
    assert traffic == pytest.approx(np.pi)  # near-lane traffic comes from the west
    path1, _, face1, _ = kerb_path(cw, 1, 6.0, 10.0)
    np.testing.assert_allclose(path1[2], [-1.0, 5.5])  # the other side crosses on the other line
    assert face1 == pytest.approx(-np.pi / 2)
