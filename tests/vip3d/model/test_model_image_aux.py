"""Image auxiliary head: centre-heatmap / depth targets from the rig's projection, and its loss by hand."""
import math

import torch

from vip3d_synthetic import RIG, make_frame

from vip3d.model.detr3d_head import project_points
from vip3d.model.image_aux import heatmap_loss, heatmap_targets

torch.set_num_threads(1)

HW, MAP_HW = (64, 112), (8, 14)  # stride 8


def test_targets_sit_on_the_projected_centre_with_its_depth_and_class():
    # a car 12 m straight ahead and a pedestrian 8 m behind the ego (ego parked at the origin)
    frame = make_frame(0, hw=HW, agents={1: (0, 12.0, 0.0, 0.0, 0.0, 0.0, None), 2: (1, -8.0, 0.0, 0.0, 0.0, 0.0, None)},
                       ego_speed_mps=0.0)
    heat, centre, log_depth = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image,
                                              HW, MAP_HW, num_classes=2)
    names = list(RIG)
    front, back = names.index("CAM_FRONT"), names.index("CAM_BACK")
    uv, depth = project_points(frame.gt_boxes[..., :3], frame.ego_to_image)
    for cam, agent, label in ((front, 0, 0), (back, 1, 1)):
        i, j = int(uv[0, cam, agent, 1] // 8), int(uv[0, cam, agent, 0] // 8)
        assert centre[0, cam, i, j] and heat[0, cam, label, i, j] == 1.0
        assert heat[0, cam, 1 - label].max() == 0.0  # the other class has nothing in this camera
        assert abs(log_depth[0, cam, i, j].exp() - depth[0, cam, agent]) < 1e-4
        # the Gaussian falls off with distance from the centre cell
        assert heat[0, cam, label, i, (j + 3) % MAP_HW[1]] < heat[0, cam, label, i, j]
    # the car is ~12 m ahead of the front camera, not of the rear one
    assert abs(depth[0, front, 0] - (12.0 - RIG["CAM_FRONT"][3][0])) < 1e-3
    assert centre.sum() == 2  # no other camera sees either centre (side cameras look sideways)


def test_agent_behind_every_camera_plane_or_invalid_gets_no_target():
    frame = make_frame(0, hw=HW, agents={1: (0, 0.5, 0.0, 0.0, 0.0, 0.0, None)}, ego_speed_mps=0.0)
    frame.gt_valid[:] = False
    heat, centre, _ = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image,
                                      HW, MAP_HW, num_classes=2)
    assert not centre.any() and heat.max() == 0.0


def test_focal_and_depth_loss_by_hand():
    heat = torch.zeros(1, 1, 1, 1, 3)
    heat[..., 0] = 1.0  # centre cell
    heat[..., 1] = 0.5  # on the Gaussian's flank
    centre = heat[:, :, 0] >= 1.0
    logits = torch.zeros(1, 1, 1, 1, 3)  # p = 1/2 everywhere
    log_depth = torch.tensor([[[[math.log(10.0), 0.0, 0.0]]]])
    depth_pred = torch.full((1, 1, 1, 3), math.log(20.0))
    heat_loss, depth_loss = heatmap_loss(logits, depth_pred, heat, centre, log_depth)
    ln2 = math.log(2.0)
    expected = 0.25 * ln2 + (0.5**4) * 0.25 * ln2 + 1.0 * 0.25 * ln2  # positive, flank, background
    assert abs(heat_loss.item() - expected) < 1e-5
    assert abs(depth_loss.item() - math.log(2.0)) < 1e-5  # |log 20 - log 10| at the one centre cell


def test_proposals_lift_the_heatmap_peak_back_to_the_agent_centre():
    from vip3d.model.image_aux import heatmap_proposals

    frame = make_frame(0, hw=HW, agents={1: (0, 15.0, 1.0, 0.0, 0.0, 0.0, None)}, ego_speed_mps=0.0)
    heat, centre, log_depth = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image,
                                              HW, MAP_HW, num_classes=2)
    logits = torch.where(heat > 0, heat * 8 - 4, torch.full_like(heat, -6.0))  # a peak where the target is 1
    points, scores, index = heatmap_proposals(logits, log_depth, frame.ego_to_image, HW, num=3)
    assert scores[0, 0] > 0.95 and scores[0, 1] < scores[0, 0]
    # the lifted point projects onto the centre of the agent's cell, at the agent's depth
    uv_p, d_p = project_points(points[:, :1], frame.ego_to_image)
    uv_g, d_g = project_points(frame.gt_boxes[:, :1, :3], frame.ego_to_image)
    cam = int(index[0, 0]) // (MAP_HW[0] * MAP_HW[1])
    assert torch.allclose(uv_p[0, cam, 0], (uv_g[0, cam, 0] // 8) * 8 + 4, atol=1e-3)
    assert abs(d_p[0, cam, 0] - d_g[0, cam, 0]) < 1e-3
    assert (points[0, 0] - frame.gt_boxes[0, 0, :3]).norm() < 1.0  # half a cell at ~14 m
    assert index[0, 0] == int(torch.nonzero(centre.flatten())[0])
