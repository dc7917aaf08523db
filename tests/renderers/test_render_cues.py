"""Cue visibility: lamps change only their own pixels, clearly; hidden-cue mode erases every cue."""
import math

import numpy as np
import pytest

from renderers.assets import agent_pose, build_agent_asset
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
