"""Cue visibility: lamps change only their own pixels, clearly; hidden-cue mode erases every cue;
cue_scale grows a cue's pixels by its square and changes nothing else."""
import math

import numpy as np
import pytest
import shapely

from renderers.assets import CUE_LAMP_GROUPS, agent_pose, build_agent_asset, head_pose
from renderers.cue_pixels import cue_masks
from renderers.sample_world import make_agent
from renderers.types import AgentKind, LampState

EGO = np.eye(4)


def lamp_pixel_box(cam, agent, groups, margin_px=2):
    """Bounding box (x0, y0, x1, y1) of the projected vertices of the agent's lamp `groups`, widened."""
    asset = build_agent_asset(agent.kind, agent.size_wlh, agent.color)
    idx = np.concatenate([asset.body.groups[g] for g in groups])
    T = agent_pose(agent)
    pts = asset.body.positions[idx] @ T[:3, :3].T + T[:3, 3]
    uv, z = cam.project_ego(pts)
    uv = uv[z > 0]
    return uv[:, 0].min() - margin_px, uv[:, 1].min() - margin_px, uv[:, 0].max() + margin_px, uv[:, 1].max() + margin_px


def changed(a, b):
    return np.any(a.rgb != b.rgb, axis=2)


def _render(renderer, world, agent, hide_cues=False):
    renderer.set_scene(world, [agent])
    return renderer.render(EGO, [agent], hide_cues=hide_cues)


@pytest.mark.parametrize("yaw", [0.0, 0.5])  # straight ahead seen from behind; turned to show the side
def test_left_indicator_changes_only_its_pixels(renderer, flat_world, rig, yaw):
    cam_i = 0
    on = make_agent(1, AgentKind.CAR, 12.0, 0.0, yaw, lamps=LampState(left_indicator_lit=True))
    off = make_agent(1, AgentKind.CAR, 12.0, 0.0, yaw, lamps=LampState())
    f_on, f_off = _render(renderer, flat_world, on)[cam_i], _render(renderer, flat_world, off)[cam_i]
    diff = changed(f_on, f_off)
    assert diff.sum() >= 8, "the lit indicator must be visible"
    x0, y0, x1, y1 = lamp_pixel_box(rig.cameras[cam_i], on, ["indicator_left"])
    ys, xs = np.nonzero(diff)
    assert ((xs + 0.5 >= x0) & (xs + 0.5 <= x1) & (ys + 0.5 >= y0) & (ys + 0.5 <= y1)).all()
    if yaw == 0.0:  # seen straight from behind, the left indicator is on the car's left half
        car_xs = np.nonzero(f_off.instance == 1)[1]
        assert xs.max() < (car_xs.min() + car_xs.max()) / 2
    # Clearly different: lit amber is much brighter in red and green than the dark unlit lamp.
    lit, unlit = f_on.rgb[diff].astype(int), f_off.rgb[diff].astype(int)
    assert (lit[:, 0] - unlit[:, 0]).mean() > 120 and (lit[:, 1] - unlit[:, 1]).mean() > 60
    assert np.array_equal(f_on.instance, f_off.instance) and np.array_equal(f_on.depth, f_off.depth)


def test_brake_lights_change_only_their_pixels(renderer, flat_world, rig):
    on = make_agent(1, AgentKind.CAR, 10.0, 0.0, 0.0, lamps=LampState(brake_lit=True))
    off = make_agent(1, AgentKind.CAR, 10.0, 0.0, 0.0, lamps=LampState())
    f_on, f_off = _render(renderer, flat_world, on)[0], _render(renderer, flat_world, off)[0]
    diff = changed(f_on, f_off)
    assert diff.sum() >= 20
    x0, y0, x1, y1 = lamp_pixel_box(rig.cameras[0], on, ["brake"])
    ys, xs = np.nonzero(diff)
    assert ((xs + 0.5 >= x0) & (xs + 0.5 <= x1) & (ys + 0.5 >= y0) & (ys + 0.5 <= y1)).all()
    assert (f_on.rgb[diff][:, 0].astype(int) - f_off.rgb[diff][:, 0]).mean() > 120


@pytest.mark.parametrize("lamps", [LampState(left_indicator_lit=True), LampState(right_indicator_lit=True),
                                   LampState(brake_lit=True),
                                   LampState(left_indicator_lit=True, right_indicator_lit=True, brake_lit=True)])
def test_hidden_cues_identical_to_unlit(renderer, flat_world, lamps):
    # Seen from behind-left so both rear lamps and a side are in view.
    lit = make_agent(1, AgentKind.CAR, 9.0, 2.5, 0.3, lamps=lamps)
    unlit = make_agent(1, AgentKind.CAR, 9.0, 2.5, 0.3, lamps=LampState())
    hidden = _render(renderer, flat_world, lit, hide_cues=True)
    plain = _render(renderer, flat_world, unlit, hide_cues=False)
    shown = _render(renderer, flat_world, lit, hide_cues=False)
    assert any(changed(s, p).any() for s, p in zip(shown, plain))  # the cue is visible when shown
    for h, p in zip(hidden, plain):
        assert np.array_equal(h.rgb, p.rgb) and np.array_equal(h.depth, p.depth)
        assert np.array_equal(h.instance, p.instance)


def test_pedestrian_head_turns_and_hidden_mode_fixes_it(renderer, flat_world):
    a = make_agent(1, AgentKind.PEDESTRIAN, 5.0, 0.0, math.pi, head_yaw=1.2)  # facing the camera
    b = make_agent(1, AgentKind.PEDESTRIAN, 5.0, 0.0, math.pi, head_yaw=0.0)
    fa, fb = _render(renderer, flat_world, a)[0], _render(renderer, flat_world, b)[0]
    diff = changed(fa, fb)
    assert diff.sum() >= 10
    ped_ys = np.nonzero(fb.instance == 1)[0]
    assert np.nonzero(diff)[0].max() < ped_ys.min() + 0.25 * (ped_ys.max() - ped_ys.min())  # only the head
    ha = _render(renderer, flat_world, a, hide_cues=True)[0]
    assert np.array_equal(ha.rgb, fb.rgb)


def test_parked_car_never_lit(renderer, flat_world):
    lit = make_agent(1, AgentKind.PARKED_CAR, 10.0, 0.0, 0.0, lamps=LampState(brake_lit=True, left_indicator_lit=True))
    dark = make_agent(1, AgentKind.PARKED_CAR, 10.0, 0.0, 0.0, lamps=LampState(headlights_on=False))
    assert np.array_equal(_render(renderer, flat_world, lit)[0].rgb, _render(renderer, flat_world, dark)[0].rgb)


def test_lamp_switch_between_keyframes_in_one_scene(renderer, flat_world):
    """Switching lamps on an already uploaded agent gives the same pixels as building it lit."""
    off = make_agent(1, AgentKind.CAR, 10.0, 0.0, 0.0, lamps=LampState())
    on = make_agent(1, AgentKind.CAR, 10.0, 0.0, 0.0, lamps=LampState(brake_lit=True, right_indicator_lit=True))
    renderer.set_scene(flat_world, [off])
    f0 = renderer.render(EGO, [off])[0]
    f1 = renderer.render(EGO, [on])[0]
    f2 = renderer.render(EGO, [off])[0]
    assert changed(f0, f1).sum() >= 20 and np.array_equal(f0.rgb, f2.rgb)
    fresh = _render(renderer, flat_world, on)[0]
    assert np.array_equal(fresh.rgb, f1.rgb)


# ---- cue_scale ----

@pytest.fixture(scope="module")
def renderer_x2(rig):
    from renderers.renderer import SixCameraRenderer

    r = SixCameraRenderer(rig, cue_scale=2.0)
    yield r
    r.close()


def cue_region(cam, agent, cue_scale):
    """Union of the projected convex hulls of the agent's cue parts (cue lamps, head) at `cue_scale`."""
    asset = build_agent_asset(agent.kind, agent.size_wlh, agent.color, cue_scale)
    T = agent_pose(agent)
    parts = [(asset.body.positions[a:b], T) for a, b, g in asset.body.lamp_parts if g in CUE_LAMP_GROUPS]
    if asset.head is not None:
        parts.append((asset.head.positions, head_pose(T, asset.head_pivot, agent, False)))
    hulls = []
    for p, Tp in parts:
        uv, z = cam.project_ego(p @ Tp[:3, :3].T + Tp[:3, 3])
        assert (z > 0.1).all() or (z <= 0).all(), "a cue part straddles the camera plane"
        if (z > 0.1).all():
            hulls.append(shapely.MultiPoint(uv).convex_hull)
    return shapely.union_all(hulls) if hulls else shapely.Polygon()


def test_cue_scale_multiplies_a_lit_indicator_by_its_square(renderer, renderer_x2, flat_world, rig):
    """The lit-minus-unlit pixels (exactly the indicator's cue mask) grow 4x at cue_scale 2."""
    on = make_agent(1, AgentKind.CAR, 10.0, 1.0, 0.0, lamps=LampState(left_indicator_lit=True))
    off = make_agent(1, AgentKind.CAR, 10.0, 1.0, 0.0, lamps=LampState())
    counts = {}
    for s, r in ((1.0, renderer), (2.0, renderer_x2)):
        f_on, f_off = _render(r, flat_world, on)[0], _render(r, flat_world, off)[0]
        diff = changed(f_on, f_off)
        mask = cue_masks(f_on, rig.cameras[0], EGO, on, build_agent_asset(on.kind, on.size_wlh, on.color, s))
        lit = mask["indicator_left"]
        assert not (diff & ~lit).any() and (lit & ~diff).sum() <= 0.01 * lit.sum() + 1  # the mask is the lamp
        counts[s] = int(diff.sum())
    assert counts[1.0] >= 50  # rear indicator at 6 m from the camera: ~8 x 8 px
    assert 0.8 * 4 <= counts[2.0] / counts[1.0] <= 1.2 * 4, counts


def test_cue_scale_multiplies_a_head_by_its_square(renderer, renderer_x2, flat_world, rig):
    ped = make_agent(1, AgentKind.PEDESTRIAN, 6.0, 0.0, math.pi / 2)  # side on: nose and brim in profile
    counts = {}
    for s, r in ((1.0, renderer), (2.0, renderer_x2)):
        f = _render(r, flat_world, ped)[0]
        head = cue_masks(f, rig.cameras[0], EGO, ped, build_agent_asset(ped.kind, ped.size_wlh, ped.color, s))["head"]
        ys = np.nonzero(f.instance == 1)[0]
        assert np.nonzero(head)[0].max() < ys.min() + 0.3 * (ys.max() - ys.min())  # the top of the figure
        counts[s] = int(head.sum())
    assert counts[1.0] >= 150
    assert 0.8 * 4 <= counts[2.0] / counts[1.0] <= 1.2 * 4, counts


def test_cue_scale_changes_no_pixel_away_from_the_cues(renderer, renderer_x2, flat_world, rig):
    """Every pixel (RGB, depth or id) that differs between cue_scale 1 and 2, in any camera, lies within
    1.5 px of a cue part's projection (at either scale)."""
    agents = [make_agent(1, AgentKind.CAR, 10.0, 1.0, 0.3, lamps=LampState(left_indicator_lit=True, brake_lit=True)),
              make_agent(2, AgentKind.TRUCK, 16.0, -5.0, 0.0, lamps=LampState(right_indicator_lit=True)),
              make_agent(3, AgentKind.PEDESTRIAN, 7.0, -2.5, math.pi / 2, head_yaw=0.8)]
    renderer.set_scene(flat_world, agents)
    renderer_x2.set_scene(flat_world, agents)
    f1, f2 = renderer.render(EGO, agents), renderer_x2.render(EGO, agents)
    total = 0
    for cam, a, b in zip(rig.cameras, f1, f2):
        diff = changed(a, b) | (a.depth != b.depth) | (a.instance != b.instance)
        if not diff.any():
            continue
        region = shapely.union_all([cue_region(cam, ag, s) for ag in agents for s in (1.0, 2.0)]).buffer(1.5)
        ys, xs = np.nonzero(diff)
        inside = shapely.contains_xy(region, xs + 0.5, ys + 0.5)
        assert inside.all(), f"{cam.name}: {(~inside).sum()} changed pixels away from the cues"
        total += len(xs)
    assert total >= 300  # the cues did grow
