"""Visibility fractions, nuScenes bins and 2D boxes from instance masks."""
import numpy as np
import pytest

from renderers.renderer import CameraFrame
from renderers.sample_world import make_agent
from renderers.types import AgentKind, Building, StaticWorld
from renderers.visibility import SilhouetteCounter, boxes_2d, visibility_fractions, visibility_token

EGO = np.eye(4)


@pytest.mark.parametrize("fraction,token", [(0.0, "1"), (0.399, "1"), (0.4, "2"), (0.599, "2"), (0.6, "3"),
                                            (0.8, "4"), (1.0, "4")])
def test_visibility_token(fraction, token):
    assert visibility_token(fraction) == token


def test_visibility_token_rejects_out_of_range():
    with pytest.raises(ValueError):
        visibility_token(1.5)


def test_boxes_2d_from_masks():
    ids = np.zeros((10, 20), np.int32)
    ids[2:5, 3:8] = 4
    ids[6, 10] = 9
    f = CameraFrame("CAM_FRONT", np.zeros((10, 20, 3), np.uint8), np.zeros((10, 20), np.float32), ids)
    empty = CameraFrame("CAM_BACK", f.rgb, f.depth, np.zeros_like(ids))
    assert boxes_2d([f, empty]) == [{4: (3, 2, 8, 5), 9: (10, 6, 11, 7)}, {}]


@pytest.mark.parametrize("kind,dist", [(AgentKind.CAR, 10.0), (AgentKind.CAR, 40.0), (AgentKind.TRUCK, 25.0),
                                       (AgentKind.BUS, 25.0), (AgentKind.PEDESTRIAN, 8.0)])
def test_unoccluded_agent_reads_fully_visible(renderer, flat_world, rig, kind, dist):
    a = make_agent(1, kind, dist, 2.0, 0.7, head_yaw=0.4)
    renderer.set_scene(flat_world, [a])
    frames = renderer.render(EGO, [a])
    v = visibility_fractions(frames, rig, EGO, [a])[1]
    assert v >= 0.95 and visibility_token(v) == "4"


def test_silhouette_area_of_a_box_face(rig):
    # A barrier board seen face-on would be partial; use a bus rear at 20 m: its rear face is
    # 2.7 m x (3.3 - 0.7 * 0.495) m; from straight behind the silhouette is that face (wheels hidden
    # behind the body's outline except below it) -> area >= face area in px, within 5 %.
    bus = make_agent(1, AgentKind.BUS, 1.701 + 20.0 + 5.75, 0.016, 0.0)
    area = SilhouetteCounter(rig).areas(EGO, bus)
    f = rig["CAM_FRONT"].K[0, 0]
    face_px = (f * 2.64 / 20.03) * (f * (3.3 - 0.7 * 0.495) / 20.03)
    assert area[1:].sum() == 0
    assert face_px <= area[0] <= 1.1 * face_px


def test_half_occluded_car(renderer, rig):
    # A car 20 m ahead (rear face at x = 1.701 + 17.7); a tall wall 8 m ahead of CAM_FRONT whose right
    # edge is on the ray through the car's centre line: the left half of the car is hidden.
    cam_x, cam_y = 1.701, 0.016
    car = make_agent(1, AgentKind.CAR, cam_x + 20.0, 3.0, 0.0)
    x_wall = cam_x + 8.0
    y_edge = cam_y + (3.0 - cam_y) * (x_wall - cam_x) / (20.0 - 2.3)
    wall = Building(np.array([x_wall + 0.5, y_edge + 10.0]), (1.0, 20.0), 0.0, 8.0)
    world = StaticWorld(buildings=[wall], ground_extent=(-100.0, -100.0, 100.0, 100.0))
    renderer.set_scene(world, [car])
    frames = renderer.render(EGO, [car])
    v = visibility_fractions(frames, rig, EGO, [car])[1]
    assert 0.42 < v < 0.58 and visibility_token(v) == "2"


def test_hidden_and_out_of_view_agents_read_zero(renderer, rig):
    hidden = make_agent(1, AgentKind.CAR, 30.0, 0.0, 0.0)
    wall = Building(np.array([12.0, 0.0]), (1.0, 30.0), 0.0, 10.0)
    renderer.set_scene(StaticWorld(buildings=[wall]), [hidden])
    frames = renderer.render(EGO, [hidden])
    assert visibility_fractions(frames, rig, EGO, [hidden]) == {1: 0.0}
    far_below = make_agent(2, AgentKind.CONE, 0.9, 0.0, 0.0)  # under the rig, in no camera's view
    assert SilhouetteCounter(rig).areas(EGO, far_below).sum() == 0


def test_agent_crossing_the_near_plane(rig):
    # A bus alongside the rig: part of it is behind CAM_FRONT_LEFT's image plane, part in front.
    bus = make_agent(1, AgentKind.BUS, 0.0, 3.5, 0.0)
    areas = SilhouetteCounter(rig).areas(EGO, bus)
    i = rig.names.index("CAM_FRONT_LEFT")
    assert 0 < areas[i] <= 400 * 225 + 1e-6
