"""The image head's lamp target (vip3d HeadConfig.lamp_target) on rendered pixels: every lit indicator
pixel and every head pixel of a SimScenes agent falls in a cell the target labels with its state."""
import math

import numpy as np
import pytest
import torch

from renderers.assets import build_agent_asset
from renderers.cue_pixels import cue_masks
from renderers.sample_world import make_agent
from renderers.types import AgentKind, LampState
from vip3d.data.cues import BRAKE, HEAD, INDICATOR
from vip3d.model.image_aux import LAMP_TARGET_MAX_CELLS, lamp_cue_targets

EGO = np.eye(4)
STRIDE = 4  # the finest FPN level's


def targets_of(agent, cam, cues: list[int], valid: list[bool]):
    """The lamp target of one agent in one camera at the rendered size, on a stride-4 map."""
    x, y, z = agent.translation
    w, l, h = agent.size_wlh
    boxes = torch.tensor([[[x, y, z, w, l, h, agent.yaw, 0.0, 0.0]]], dtype=torch.float32)
    label = torch.tensor([[1 if agent.kind == AgentKind.PEDESTRIAN else 0]])
    ego_to_image = torch.from_numpy(cam.K @ np.linalg.inv(cam.T_ego_cam)[:3]).float()[None, None]
    return lamp_cue_targets(boxes, label, torch.tensor([[True]]), torch.tensor([[cues]]), torch.tensor([[valid]]),
                            ego_to_image, (cam.height, cam.width), (cam.height // STRIDE, cam.width // STRIDE))


def cells_of(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.nonzero(mask)
    return v // STRIDE, u // STRIDE


@pytest.mark.parametrize("distance_m, lateral_m, yaw", [(10.0, 0.0, 0.0), (20.0, -3.5, 0.3), (30.0, 3.5, -0.2)])
def test_lit_indicator_pixels_fall_in_cells_labelled_left(renderer, flat_world, rig, distance_m, lateral_m, yaw):
    cam = rig["CAM_FRONT"]
    car = make_agent(1, AgentKind.CAR, distance_m, lateral_m, yaw, lamps=LampState(left_indicator_lit=True))
    renderer.set_scene(flat_world, [car])
    frame = renderer.render(EGO, [car])[0]
    lit = cue_masks(frame, cam, EGO, car, build_agent_asset(car.kind, car.size_wlh, car.color))["indicator_left"]
    assert lit.sum() >= 2
    t = targets_of(car, cam, [1, 0, 0], [True, True, False])  # indicator left, brake off
    i, j = cells_of(lit)
    assert t.known[0, 0, INDICATOR, i, j].all() and (t.classes[0, 0, INDICATOR, i, j] == 1).all()
    assert t.known[0, 0, BRAKE, i, j].all() and not t.known[0, 0, HEAD].any()
    # four squares (the lamp corners'), of 0.35 m or a cell, none further than that and a cell from the
    # car's pixels (a box corner lies just outside the rounded body)
    on = t.known[0, 0, INDICATOR]
    side = 2 * LAMP_TARGET_MAX_CELLS + 1
    assert 9 <= int(on.sum()) <= 4 * side**2
    ci, cj = cells_of(frame.instance == car.instance_id)
    car_cells = np.zeros(on.shape, bool)
    car_cells[ci, cj] = True
    grown = torch.nn.functional.max_pool2d(torch.from_numpy(car_cells)[None, None].float(), side + 2, 1,
                                           LAMP_TARGET_MAX_CELLS + 1)[0, 0] > 0
    assert not (on & ~grown).any(), (on & ~grown).nonzero().tolist()


def test_head_pixels_fall_in_cells_labelled_with_the_head_cue(renderer, flat_world, rig):
    cam = rig["CAM_FRONT"]
    ped = make_agent(2, AgentKind.PEDESTRIAN, 12.0, 2.0, math.pi / 2, head_yaw=1.3)
    renderer.set_scene(flat_world, [ped])
    frame = renderer.render(EGO, [ped])[0]
    head = cue_masks(frame, cam, EGO, ped, build_agent_asset(ped.kind, ped.size_wlh, ped.color))["head"]
    assert head.sum() >= 4
    t = targets_of(ped, cam, [0, 0, 1], [False, False, True])  # looking left
    i, j = cells_of(head)
    assert t.known[0, 0, HEAD, i, j].all() and (t.classes[0, 0, HEAD, i, j] == 1).all()
    side = 2 * LAMP_TARGET_MAX_CELLS + 1
    assert not t.known[0, 0, INDICATOR].any() and int(t.known[0, 0, HEAD].sum()) <= side**2
