"""Cue part masks from instance + depth: pixel centres lifted exactly; a lamp's mask is its lit pixels."""
import numpy as np
import pytest

from renderers.assets import build_agent_asset
from renderers.cue_pixels import cue_masks, surface_points
from renderers.sample_world import make_agent
from renderers.types import AgentKind, LampState

EGO = np.eye(4)


def test_surface_points_lift_pixel_centres(rig):
    cam = rig["CAM_FRONT"]
    depth = np.zeros((cam.height, cam.width), np.float32)
    u, v = 300, 40
    depth[v, u] = 10.0
    pts = surface_points(depth, cam, EGO)
    assert np.isnan(pts[0, 0]).all()  # nothing there
    uv, z = cam.project_ego(pts[v, u][None])
    np.testing.assert_allclose(uv[0], [u + 0.5, v + 0.5], atol=1e-9)
    assert z[0] == pytest.approx(10.0)


@pytest.mark.parametrize("kind, lamps, group", [
    (AgentKind.TRUCK, LampState(left_indicator_lit=True), "indicator_left"),  # its left faces the camera
    (AgentKind.BUS, LampState(brake_lit=True), "brake"),
])
def test_lamp_mask_is_exactly_its_lit_pixels(renderer, flat_world, rig, kind, lamps, group):
    """Seen from behind and the side, the pixels that light up are the lamp group's mask."""
    on = make_agent(1, kind, 18.0, -3.5, 0.3, lamps=lamps)
    off = make_agent(1, kind, 18.0, -3.5, 0.3, lamps=LampState())
    renderer.set_scene(flat_world, [on])
    f_on = renderer.render(EGO, [on])[0]
    f_off = renderer.render(EGO, [off])[0]
    lit = np.any(f_on.rgb != f_off.rgb, axis=2)
    masks = cue_masks(f_on, rig["CAM_FRONT"], EGO, on, build_agent_asset(kind, on.size_wlh, on.color))
    assert "head" not in masks and lit.sum() >= 20
    assert np.array_equal(masks[group], lit)
