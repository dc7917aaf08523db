"""Agent and static meshes: inside their boxes, asymmetric front/back, lamps where they belong."""
import numpy as np
import pytest

from renderers.assets import CUE_LAMP_GROUPS, LAMP_COLORS, build_agent_asset, lamp_colors
from renderers.rig import yaw_rotation
from renderers.sample_world import SIZES, sample_town
from renderers.static_mesh import DASH_M, GAP_M, STRIPE_M, _dashes, _zebra, static_world_soup
from renderers.types import AgentKind, LampState

VEHICLES = [AgentKind.CAR, AgentKind.TRUCK, AgentKind.BUS]


@pytest.mark.parametrize("kind", list(AgentKind))
@pytest.mark.parametrize("scale", [0.7, 1.0, 1.3])
def test_mesh_inside_its_box(kind, scale):
    w, l, h = np.array(SIZES[kind]) * scale
    asset = build_agent_asset(kind, (w, l, h), (0.5, 0.5, 0.5))
    half = np.array([l, w, h]) / 2 + 1e-5
    assert (np.abs(asset.body.positions) <= half).all()
    assert np.isclose(asset.body.positions[:, 2].min(), -h / 2)  # standing on the box bottom
    if asset.head is not None:  # the head stays inside for any head yaw
        for yaw in np.linspace(-np.pi, np.pi, 13):
            p = asset.head.positions @ yaw_rotation(yaw).T + asset.head_pivot
            assert (np.abs(p) <= half).all()


@pytest.mark.parametrize("kind", VEHICLES)
def test_vehicle_lamps_front_and_rear(kind):
    w, l, h = SIZES[kind]
    body = build_agent_asset(kind, (w, l, h), (0.5, 0.5, 0.5)).body
    x = {g: body.positions[ix, 0] for g, ix in body.groups.items()}
    y = {g: body.positions[ix, 1] for g, ix in body.groups.items()}
    assert x["headlight"].min() > 0 and x["tail"].max() < 0 and x["brake"].max() < 0
    for side, sign in (("indicator_left", 1), ("indicator_right", -1)):
        assert (sign * y[side] > 0).all()  # left = +y
        assert x[side].max() == pytest.approx(l / 2) and x[side].min() == pytest.approx(-l / 2)  # front and rear


def end_glass_centroid(body):
    """Area-weighted mean x of glass faces that look forwards or backwards (windscreens, rear windows)."""
    tri = body.positions.reshape(-1, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    glass = np.all(np.isclose(body.colors[::3, :3], (0.05, 0.08, 0.12)), axis=1)
    sel = glass & (np.abs(body.normals[::3, 0]) > 0.3)
    return float((tri[sel, :, 0].mean(axis=1) * area[sel]).sum() / area[sel].sum())


@pytest.mark.parametrize("kind", VEHICLES)
def test_vehicle_front_differs_from_back(kind):
    """Front and back look different (a detector must be able to tell heading): windscreen glass
    outweighs rear glass (truck, bus), or the cabin sits behind a long bonnet (car)."""
    w, l, h = SIZES[kind]
    c = end_glass_centroid(build_agent_asset(kind, (w, l, h), (0.5, 0.5, 0.5)).body)
    assert abs(c) > 0.05 * l, c


def test_lamp_colors_lit_vs_unlit():
    body = build_agent_asset(AgentKind.CAR, SIZES[AgentKind.CAR], (0.5, 0.5, 0.5)).body
    on = lamp_colors(body, LampState(left_indicator_lit=True, brake_lit=True))
    off = lamp_colors(body, LampState(headlights_on=False))
    il, br, hl = body.groups["indicator_left"], body.groups["brake"], body.groups["headlight"]
    np.testing.assert_allclose(on[il, :3], np.tile(LAMP_COLORS["indicator_left"][0], (len(il), 1)))
    np.testing.assert_allclose(off[il, :3], np.tile(LAMP_COLORS["indicator_left"][1], (len(il), 1)))
    assert on[br, 0].min() > 1.0 and off[br, 0].max() < 0.2 and off[hl, 0].max() < 0.5
    assert np.array_equal(on[body.groups["indicator_right"]], off[body.groups["indicator_right"]])


@pytest.mark.parametrize("kind", VEHICLES)
def test_cue_scale_grows_each_cue_lamp_about_its_own_centre(kind):
    """At cue_scale 2 every cue lamp box doubles about its centre; every other vertex is untouched."""
    a1 = build_agent_asset(kind, SIZES[kind], (0.5, 0.5, 0.5)).body
    a2 = build_agent_asset(kind, SIZES[kind], (0.5, 0.5, 0.5), cue_scale=2.0).body
    cue = np.zeros(len(a1.positions), bool)
    for start, stop, group in a1.lamp_parts:
        if group not in CUE_LAMP_GROUPS:
            continue
        cue[start:stop] = True
        p1, p2 = a1.positions[start:stop], a2.positions[start:stop]
        np.testing.assert_allclose(p2.min(0) + p2.max(0), p1.min(0) + p1.max(0), atol=1e-6)  # same centre
        np.testing.assert_allclose(p2.max(0) - p2.min(0), 2 * (p1.max(0) - p1.min(0)), atol=1e-6)
    # 2 tail + 2 or 3 brake + 2 left + 2 right indicators
    assert sum(g in CUE_LAMP_GROUPS for *_, g in a1.lamp_parts) == (9 if kind is AgentKind.CAR else 8)
    assert np.array_equal(a1.positions[~cue], a2.positions[~cue])  # body, wheels, glass, headlights
    assert np.array_equal(a1.normals, a2.normals) and np.array_equal(a1.colors, a2.colors)


def test_cue_scale_grows_the_head_about_its_base():
    """A pedestrian's head (with nose, cap and brim) doubles upwards from its base; the body stays."""
    kind = AgentKind.PEDESTRIAN
    a1 = build_agent_asset(kind, SIZES[kind], (0.5, 0.5, 0.5))
    a2 = build_agent_asset(kind, SIZES[kind], (0.5, 0.5, 0.5), cue_scale=2.0)
    assert np.array_equal(a1.body.positions, a2.body.positions)
    assert np.array_equal(a1.head_pivot, a2.head_pivot)
    p1, p2 = a1.head.positions, a2.head.positions
    assert p1[:, 2].min() == pytest.approx(0.02) and p2[:, 2].min() == pytest.approx(0.02)  # still on the neck
    np.testing.assert_allclose(p2.max(0) - p2.min(0), 2 * (p1.max(0) - p1.min(0)), atol=1e-6)
    np.testing.assert_allclose(p2[:, :2], 2 * p1[:, :2], atol=1e-6)  # about the neck axis


def test_cue_scale_one_is_the_realistic_mesh_and_must_be_positive():
    a = build_agent_asset(AgentKind.CAR, SIZES[AgentKind.CAR], (0.5, 0.5, 0.5))
    b = build_agent_asset(AgentKind.CAR, SIZES[AgentKind.CAR], (0.5, 0.5, 0.5), cue_scale=1.0)
    assert np.array_equal(a.body.positions, b.body.positions)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="cue_scale must be a finite number > 0"):
            build_agent_asset(AgentKind.CAR, SIZES[AgentKind.CAR], (0.5, 0.5, 0.5), cue_scale=bad)


def test_dashes_and_zebra():
    dashes = _dashes(np.array([[0.0, 0.0], [20.0, 0.0]]))
    assert [tuple(d[[0, -1], 0]) for d in dashes] == [(0.0, DASH_M), (DASH_M + GAP_M, 2 * DASH_M + GAP_M),
                                                       (18.0, 20.0)]
    stripes = _zebra(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 7.0], [0.0, 7.0]]))
    assert len(stripes) == 7  # 0-0.5, 1-1.5, ..., 6-6.5 m
    np.testing.assert_allclose(stripes[1], [[0, 1], [4, 1], [4, 1.5], [0, 1.5]])
    assert STRIPE_M == 0.5


def test_static_world_soup_layers():
    soup = static_world_soup(sample_town())
    z = soup.positions[:, 2]
    assert z.min() == pytest.approx(-0.02) and z.max() > 5.0
    up = soup.normals[:, 2] > 0.99
    assert {round(float(v), 3) for v in np.unique(z[up & (z < 0.2)])} == {-0.02, 0.0, 0.01, 0.15}
