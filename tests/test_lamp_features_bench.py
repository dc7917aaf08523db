"""benchmarks/lamp_features.py: its lamp points sit on SimScenes' car lamps, its boxes go into the ego
frame, and its pixel patches are the pixels around a point's projection."""

import numpy as np
import pytest
import torch

from renderers.assets import car_soup



@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("lamp_features")


@pytest.mark.parametrize("wlh", [(1.9, 4.5, 1.5), (1.7, 3.9, 1.4), (2.0, 5.0, 1.8)])
def test_car_lamp_points_are_the_centres_of_the_rendered_car_lamps(bench, wlh):
    w, l, h = wlh
    soup = car_soup(w, l, h, (0.5, 0.5, 0.5))
    centres: dict[str, list[np.ndarray]] = {}
    for start, stop, group in soup.lamp_parts:
        p = soup.positions[start:stop]
        centres.setdefault(group, []).append((p.min(axis=0) + p.max(axis=0)) / 2)
    points = bench.box_points(np.zeros((1, 3)), np.array([[w, l, h]]), np.zeros(1), bench.car_lamp_units(w, h))[0]
    # front left / right indicator, rear left / right indicator, rear left / right brake light
    groups = ("indicator_left", "indicator_right", "indicator_left", "indicator_right", "brake", "brake")
    for point, group in zip(points, groups):
        gap = min(np.linalg.norm(point - c) for c in centres[group])
        # the lamp's centre but for its depth along the car (0.08 m: the point is on the lamp's outer face)
        assert gap < 0.1, (group, point, centres[group])
        nearest = min(centres[group], key=lambda c: np.linalg.norm(point - c))
        assert np.abs(point[1:] - nearest[1:]).max() < 0.03  # across and up: on the lamp's face


def test_ego_boxes_undo_the_ego_pose(bench):
    class Agent:
        translation = np.array([12.0, 7.0, 1.0])
        size_wlh = np.array([1.9, 4.5, 1.5])
        yaw = 1.0

    T = np.eye(4)
    c, s = np.cos(0.4), np.sin(0.4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [10.0, 5.0, 0.0]
    centre, size, yaw = bench.ego_boxes([Agent()], T)
    back = T[:3, :3] @ centre[0] + T[:3, 3]
    assert back == pytest.approx(Agent.translation)
    assert yaw[0] == pytest.approx(0.6)
    assert size[0] == pytest.approx(Agent.size_wlh)


def test_pixel_patches_are_the_pixels_around_the_projection_averaged_over_the_cameras_that_see_it(bench):
    images = torch.arange(2 * 3 * 20 * 30, dtype=torch.float32).reshape(2, 3, 20, 30)
    K = torch.tensor([[10.0, 0, 15], [0, 10.0, 10], [0, 0, 1]])
    # camera 0 looks along ego +x (optical z = ego x, u = -y, v = -z); camera 1 the same but shifted 0.2 m to the left
    R = torch.tensor([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
    e2i = torch.stack([K @ torch.cat([R, torch.zeros(3, 1)], 1),
                       K @ torch.cat([R, (-R @ torch.tensor([0.0, 0.2, 0]))[:, None]], 1)])
    point = torch.tensor([[2.0, -0.3, 0.1]])  # camera 0: u = 15 + 10 * 0.3 / 2 = 16.5, v = 10 - 0.5 = 9.5
    got = bench.pixel_patches(images, point, e2i, patch=3)
    # camera 1 sees it at u = 15 + 10 * 0.5 / 2 = 17.5: pixels (row 9, col 16) and (row 9, col 17), each 3 x 3
    want = (images[0, :, 8:11, 15:18] + images[1, :, 8:11, 16:19]).reshape(-1) / 2
    assert got[0] == pytest.approx(want)
    behind = bench.pixel_patches(images, torch.tensor([[-2.0, 0.0, 0.0]]), e2i, patch=3)
    assert torch.count_nonzero(behind) == 0  # no camera sees it: zeros


def test_matched_detections_pair_each_agent_with_the_detection_of_its_class_within_two_metres(bench):
    from types import SimpleNamespace

    boxes = torch.tensor([[10.0, 0, 0, 1.9, 4.5, 1.5, 0, 0, 0],  # a car at (10, 0)
                          [10.5, 0.5, 0, 0.6, 0.6, 1.8, 0, 0, 0],  # a pedestrian next to it
                          [30.0, 5, 0, 1.9, 4.5, 1.5, 0, 0, 0]])  # a car far from every agent
    pred = SimpleNamespace(boxes=boxes, labels=torch.tensor([0, 1, 0]), query_features=torch.eye(3, 4))
    detector = SimpleNamespace(detect=lambda frame, trajectories: pred)
    agents = [SimpleNamespace(label=1), SimpleNamespace(label=0), SimpleNamespace(label=0)]
    centre = np.array([[10.2, 0.0, 0], [10.0, 1.0, 0], [20.0, 0, 0]])  # the pedestrian sits nearer the car box
    got = bench.matched_detections(detector, None, agents, centre)
    assert got[0][0][0] == pytest.approx(10.5) and got[0][1] == pytest.approx(np.eye(3, 4)[1])  # its class only
    assert got[1][0][0] == pytest.approx(10.0) and got[1][1] == pytest.approx(np.eye(3, 4)[0])
    assert got[2] is None  # 10 m from the nearest car box


def test_pooled_level_is_the_max_over_the_window_of_cells_around_each_cell(bench):
    level = torch.zeros(1, 2, 3, 6, 7)
    level[0, 1, 2, 4, 5] = 3.0  # camera 1, channel 2, row 4, column 5
    level[0, 0, 0] = -1.0  # negative everywhere: the border's padding never wins
    pooled = bench.pooled_level(level, 2)
    assert pooled.shape == level.shape
    lit = pooled[0, 1, 2] == 3.0
    rows, cols = torch.nonzero(lit, as_tuple=True)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (2, 5, 3, 6)  # within 2 cells of (4, 5), on the map
    assert int(lit.sum()) == 4 * 4 and torch.count_nonzero(pooled[0, 0, 2]) == 0  # the other camera: untouched
    assert torch.all(pooled[0, 0, 0] == -1.0)


def test_shifted_points_move_each_box_rigidly_by_the_distance_in_the_horizontal_plane(bench):
    boxes = [torch.tensor([[10.0, 0, 0], [11.0, 1, 0.5]], dtype=torch.float64), torch.tensor([[20.0, -3, 1]], dtype=torch.float64)]
    got = bench.shifted_points(boxes, 0.5, np.random.default_rng(3))
    moves = got - torch.cat(boxes)
    assert moves[:, 2].abs().max() == 0  # horizontal
    assert moves[:, :2].norm(dim=-1) == pytest.approx(torch.full((3,), 0.5, dtype=torch.float64))
    assert moves[0] == pytest.approx(moves[1])  # one box's points together
    assert not torch.allclose(moves[0], moves[2])  # each box its own direction


def test_pixel_error_is_the_projections_distance_averaged_over_the_cameras_that_see_both(bench):
    K = torch.tensor([[10.0, 0, 15], [0, 10.0, 10], [0, 0, 1]])
    R = torch.tensor([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])  # optical z = ego x, u = -y, v = -z
    e2i = torch.stack([K @ torch.cat([R, torch.zeros(3, 1)], 1),
                       K @ torch.cat([R, (-R @ torch.tensor([0.0, 0.2, 0]))[:, None]], 1)])
    reference = torch.tensor([[2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]], dtype=torch.float64)
    points = reference + torch.tensor([[0.0, 0.0, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    got = bench.pixel_error(points, reference, e2i, (20, 30))
    assert got[0] == pytest.approx(0.0)
    assert got[1] == pytest.approx(10 * 0.4 / 2)  # 0.4 m across at 2 m depth, f = 10 px, in both cameras
    assert torch.isnan(got[2])  # behind both cameras
    # a point that leaves one camera's image counts only the camera that sees both
    far = torch.tensor([[2.0, -2.8, 0.0]], dtype=torch.float64)  # camera 0: u = 15 + 14 = 29; camera 1: u = 30
    one = bench.pixel_error(far, torch.tensor([[2.0, -2.6, 0.0]], dtype=torch.float64), e2i, (20, 30))
    assert one[0] == pytest.approx(10 * 0.2 / 2)
