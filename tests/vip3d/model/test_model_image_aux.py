"""Image auxiliary head: centre-heatmap / depth targets from the rig's projection, and its loss by hand;
the lamp target (HeadConfig.lamp_target) likewise."""
import math

import pytest
import torch
from vip3d_synthetic import RIG, make_frame

from vip3d.config import HeadConfig
from vip3d.data.cues import BRAKE, HEAD, INDICATOR, NUM_CUE_LOGITS
from vip3d.model.detr3d_head import BOX_KEYPOINTS, project_points
from vip3d.model.image_aux import (DEPTH_TARGET_MIN_HEAT, LAMP_TARGET_MAX_CELLS, LAMP_TARGET_RADIUS_M,
                                   HeatmapTargets, ImageAuxHead, ImageAuxOutput, LampCueTargets, heatmap_loss,
                                   heatmap_targets, lamp_cue_loss, lamp_cue_targets)

torch.set_num_threads(1)

HW, MAP_HW = (64, 112), (8, 14)  # stride 8


def test_targets_sit_on_the_projected_centre_with_its_depth_and_class():
    # a car 12 m straight ahead and a pedestrian 8 m behind the ego (ego parked at the origin)
    frame = make_frame(0, hw=HW, agents={1: (0, 12.0, 0.0, 0.0, 0.0, 0.0, None), 2: (1, -8.0, 0.0, 0.0, 0.0, 0.0, None)},
                       ego_speed_mps=0.0)
    t = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image, HW, MAP_HW, num_classes=2)
    heat, centre, log_depth, offset = t.heat, t.centre, t.log_depth, t.offset
    names = list(RIG)
    front, back = names.index("CAM_FRONT"), names.index("CAM_BACK")
    uv, depth = project_points(frame.gt_boxes[..., :3], frame.ego_to_image)
    for cam, agent, label in ((front, 0, 0), (back, 1, 1)):
        i, j = int(uv[0, cam, agent, 1] // 8), int(uv[0, cam, agent, 0] // 8)
        assert centre[0, cam, i, j] and heat[0, cam, label, i, j] == 1.0
        assert heat[0, cam, 1 - label].max() == 0.0  # the other class has nothing in this camera
        assert abs(log_depth[0, cam, i, j].exp() - depth[0, cam, agent]) < 1e-4
        # the centre's place inside its cell: (u / 8 - j, v / 8 - i)
        assert torch.allclose(offset[0, cam, :, i, j], uv[0, cam, agent] / 8 - torch.tensor([j, i]), atol=1e-5)
        # the Gaussian falls off with distance from the centre cell
        assert heat[0, cam, label, i, (j + 3) % MAP_HW[1]] < heat[0, cam, label, i, j]
    # the car is ~12 m ahead of the front camera, not of the rear one
    assert abs(depth[0, front, 0] - (12.0 - RIG["CAM_FRONT"][3][0])) < 1e-3
    assert centre.sum() == 2  # no other camera sees either centre (side cameras look sideways)
    assert offset[~centre.unsqueeze(2).expand_as(offset)].abs().max() == 0.0
    # depth targets: the centre cells and the neighbours their Gaussian covers, with the centre's depth
    assert (t.depth_cells >= centre).all() and t.depth_cells.sum() > centre.sum()
    assert t.depth_cells.equal(heat.amax(dim=2) >= DEPTH_TARGET_MIN_HEAT)
    cam_front = t.log_depth[0, front][t.depth_cells[0, front]]
    assert torch.allclose(cam_front.exp(), depth[0, front, 0].expand_as(cam_front), atol=1e-4)


def test_agent_behind_every_camera_plane_or_invalid_gets_no_target():
    frame = make_frame(0, hw=HW, agents={1: (0, 0.5, 0.0, 0.0, 0.0, 0.0, None)}, ego_speed_mps=0.0)
    frame.gt_valid[:] = False
    t = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image, HW, MAP_HW, num_classes=2)
    assert not t.centre.any() and not t.depth_cells.any() and t.heat.max() == 0.0


def test_focal_and_depth_loss_by_hand():
    heat = torch.zeros(1, 1, 1, 1, 3)
    heat[..., 0] = 1.0  # centre cell
    heat[..., 1] = 0.5  # on the Gaussian's flank
    centre = heat[:, :, 0] >= 1.0
    logits = torch.zeros(1, 1, 1, 1, 3)  # p = 1/2 everywhere
    log_depth = torch.tensor([[[[math.log(10.0), 0.0, 0.0]]]])
    depth_pred = torch.full((1, 1, 1, 3), math.log(20.0))
    offset = torch.zeros(1, 1, 2, 1, 3)
    offset[..., 0] = torch.tensor([0.25, 0.75]).view(1, 1, 2, 1)
    offset_pred = torch.full((1, 1, 2, 1, 3), 0.5)  # off by 0.25 in u and 0.25 in v at the centre
    depth_cells = torch.tensor([[[[True, True, False]]]])  # the centre and the flank cell
    log_depth[..., 1] = math.log(40.0)
    target = HeatmapTargets(heat, centre, depth_cells, log_depth, offset)
    heat_loss, depth_loss, offset_loss = heatmap_loss(ImageAuxOutput(logits, depth_pred, offset_pred), target)
    ln2 = math.log(2.0)
    expected = 0.25 * ln2 + (0.5**4) * 0.25 * ln2 + 1.0 * 0.25 * ln2  # positive, flank, background
    assert abs(heat_loss.item() - expected) < 1e-5
    assert abs(depth_loss.item() - math.log(2.0)) < 1e-5  # (|log 20 - log 10| + |log 20 - log 40|) / 2 cells
    assert abs(offset_loss.item() - 0.5) < 1e-6  # |0.5 - 0.25| + |0.5 - 0.75|


def test_proposals_lift_the_heatmap_peak_back_to_the_agent_centre():
    from vip3d.model.image_aux import heatmap_proposals

    frame = make_frame(0, hw=HW, agents={1: (0, 15.0, 1.0, 0.0, 0.0, 0.0, None)}, ego_speed_mps=0.0)
    t = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image, HW, MAP_HW, num_classes=2)
    heat, centre, log_depth, offset = t.heat, t.centre, t.log_depth, t.offset
    logits = torch.where(heat > 0, heat * 8 - 4, torch.full_like(heat, -6.0))  # a peak where the target is 1
    uv_g, d_g = project_points(frame.gt_boxes[:, :1, :3], frame.ego_to_image)
    for off, expect_uv in ((torch.full_like(offset, 0.5), lambda uv: (uv // 8) * 8 + 4),  # the cell's middle
                           (offset, lambda uv: uv)):  # the true offset: the agent's own pixel
        points, scores, index = heatmap_proposals(ImageAuxOutput(logits, log_depth, off), frame.ego_to_image, HW, num=3)
        assert scores[0, 0] > 0.95 and scores[0, 1] < scores[0, 0]
        assert index[0, 0] == int(torch.nonzero(centre.flatten())[0])
        uv_p, d_p = project_points(points[:, :1], frame.ego_to_image)
        cam = int(index[0, 0]) // (MAP_HW[0] * MAP_HW[1])
        assert torch.allclose(uv_p[0, cam, 0], expect_uv(uv_g[0, cam, 0]), atol=1e-3)
        assert abs(d_p[0, cam, 0] - d_g[0, cam, 0]) < 1e-3  # at the agent's depth
    assert (points[0, 0] - frame.gt_boxes[0, 0, :3]).norm() < 1e-3  # with the true offset: the agent's centre


def test_camera_rays_point_from_the_camera_through_their_pixels():
    from vip3d.model.image_aux import camera_rays

    frame = make_frame(0, hw=HW, agents={}, ego_speed_mps=0.0)
    rays = camera_rays(frame.ego_to_image, HW, MAP_HW)  # (1, N, 3, h, w)
    assert rays.shape == (1, len(RIG), 3, *MAP_HW)
    assert torch.allclose(rays.norm(dim=2), torch.ones(1, len(RIG), *MAP_HW), atol=1e-5)
    P = frame.ego_to_image[0].double()
    centres = -torch.linalg.solve(P[:, :, :3], P[:, :, 3:]).squeeze(-1)  # (N, 3) camera centres, ego frame
    for cam, i, j in ((0, 0, 0), (1, 3, 7), (len(RIG) - 1, 7, 13)):
        point = centres[cam] + 10.0 * rays[0, cam, :, i, j].double()  # 10 m along the ray
        uv, depth = project_points(point.float().view(1, 1, 3), frame.ego_to_image)
        assert depth[0, cam, 0] > 0  # in front of the camera
        assert torch.allclose(uv[0, cam, 0], torch.tensor([(j + 0.5) * 8, (i + 0.5) * 8]), atol=1e-3)
    # the front camera's rays look forward (+x), the back camera's backward
    names = list(RIG)
    assert rays[0, names.index("CAM_FRONT"), 0].min() > 0 and rays[0, names.index("CAM_BACK"), 0].max() < 0



def test_depth_targets_of_overlapping_agents_take_the_nearer_one_except_at_a_centre():
    # two cars ahead, 6 m and 9 m away, the far one lowered so that its centre lies inside the near
    # one's Gaussian (on a stride-2 map, so that both Gaussians span several cells)
    frame = make_frame(0, hw=HW, agents={1: (0, 6.0, 0.0, 0.0, 0.0, 0.0, None), 2: (0, 9.0, 0.3, 0.0, 0.0, 0.0, None)},
                       ego_speed_mps=0.0)
    frame.gt_boxes[0, 1, 2] = 0.3

    def targets(*agents):
        valid = torch.zeros_like(frame.gt_valid)
        valid[0, list(agents)] = True
        return heatmap_targets(frame.gt_boxes, frame.gt_labels, valid, frame.ego_to_image, HW, (32, 56), num_classes=2)

    both, near, far = targets(0, 1), targets(0), targets(1)
    assert both.depth_cells.equal(near.depth_cells | far.depth_cells)
    centre_of_far = far.centre & near.depth_cells
    assert centre_of_far.any()  # the far car's centre cell is covered by the near car
    # at the far car's centre cell: the far car's own depth; elsewhere where both cover: the nearer car's
    assert torch.allclose(both.log_depth[centre_of_far], far.log_depth[centre_of_far])
    rest = near.depth_cells & far.depth_cells & ~both.centre
    assert rest.any() and torch.allclose(both.log_depth[rest], near.log_depth[rest])
    assert (near.log_depth[rest] < far.log_depth[rest]).all()
    at_far = far.centre.unsqueeze(2).expand_as(far.offset)
    assert torch.allclose(both.offset[at_far], far.offset[at_far])


def test_targets_ignore_padded_and_unseen_agents_exactly():
    # the targets are computed over the agents some camera sees only: padding slots, an invalid agent
    # and one behind every camera plane (0.5 m ahead, under the rig) must change no value
    agents = {1: (0, 12.0, 0.0, 0.0, 0.0, 0.0, None), 2: (1, -8.0, 1.0, 0.0, 0.0, 0.0, None),
              3: (0, 0.5, 0.0, 0.0, 0.0, 0.0, None), 4: (0, 7.0, -6.0, 0.0, 0.0, 0.0, None)}
    frame = make_frame(0, hw=HW, agents=agents, ego_speed_mps=0.0, max_agents=7)  # 3 padding slots
    seen = [0, 1]  # agent 4 is made invalid, agent 3 no camera sees
    frame.gt_valid[0, 3] = False
    full = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image, HW, MAP_HW, 2)
    alone = heatmap_targets(frame.gt_boxes[:, seen], frame.gt_labels[:, seen], frame.gt_valid[:, seen],
                            frame.ego_to_image, HW, MAP_HW, 2)
    assert full.heat.max() == 1.0 and full.centre.sum() == 2
    for name in ("heat", "centre", "depth_cells", "log_depth", "offset"):
        assert getattr(full, name).equal(getattr(alone, name)), name
    # no agent seen at all: empty targets of the right shape
    frame.gt_valid[:] = False
    none = heatmap_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.ego_to_image, HW, MAP_HW, 2)
    assert none.heat.shape == full.heat.shape and none.heat.max() == 0.0 and not none.depth_cells.any()


def lamp_frame():
    """A car 12 m ahead (indicator left, brake on), a pedestrian 8 m behind (head ahead), on a stride-4 map."""
    frame = make_frame(0, hw=HW, agents={1: (0, 12.0, 0.0, 0.0, 0.0, 0.0, None), 2: (1, -8.0, 0.0, 0.0, 0.0, 0.0, None)},
                       ego_speed_mps=0.0)
    return frame


def lamp_targets(frame, map_hw=(16, 28)):
    return lamp_cue_targets(frame.gt_boxes, frame.gt_labels, frame.gt_valid, frame.gt_cues, frame.gt_cues_valid,
                            frame.ego_to_image, HW, map_hw)


def test_lamp_targets_label_the_squares_around_the_projected_lamps_with_the_agents_cues():
    frame = lamp_frame()
    t = lamp_targets(frame)
    names = list(RIG)
    front, back = names.index("CAM_FRONT"), names.index("CAM_BACK")
    units = torch.tensor(BOX_KEYPOINTS)
    for cam, agent, kps, attrs in ((front, 0, (1, 2, 3, 4), (INDICATOR, BRAKE)), (back, 1, (5,), (HEAD,))):
        x, y, z, w, l, h = frame.gt_boxes[0, agent, :6].tolist()
        # yaw 0: a keypoint (ux, uy, uz) in box units is (x + ux l, y + uy w, z + uz h)
        pts = torch.tensor([[x + units[k, 0] * l, y + units[k, 1] * w, z + units[k, 2] * h] for k in kps])
        uv, depth = project_points(pts[None], frame.ego_to_image)
        expected = torch.zeros(16, 28, dtype=torch.bool)
        for p in range(len(kps)):
            i, j = int(uv[0, cam, p, 1] // 4), int(uv[0, cam, p, 0] // 4)
            fx = float(frame.intrinsics[0, cam, 0, 0])
            r = min(max(math.ceil(LAMP_TARGET_RADIUS_M * fx / float(depth[0, cam, p]) / 4), 1), LAMP_TARGET_MAX_CELLS)
            expected[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1] = True
        for k in range(3):
            want = expected if k in attrs else torch.zeros_like(expected)
            assert t.known[0, cam, k].equal(want), (cam, k)
            assert t.classes[0, cam, k][want].eq(frame.gt_cues[0, agent, k]).all()
    assert frame.gt_cues[0, 0, INDICATOR] == 1 and frame.gt_cues[0, 0, BRAKE] == 1  # make_frame's iid 1: left, on
    # the side cameras see neither agent's lamps
    assert int(t.known.sum()) == int(t.known[0, front].sum() + t.known[0, back].sum())


def test_lamp_targets_take_the_nearer_agent_and_skip_invalid_or_cueless_ones():
    # two cars ahead, 8 m and 11 m, the far one showing other cues: where their squares meet, the near
    # one's (also where its hidden front lamps meet the far car's rear ones, which are nearer the camera)
    frame = make_frame(0, hw=HW, agents={1: (0, 8.0, 0.0, 0.0, 0.0, 0.0, None), 2: (0, 11.0, 0.4, 0.0, 0.0, 0.0, None)},
                       ego_speed_mps=0.0)
    def alone(m):
        f = make_frame(0, hw=HW, agents={1: (0, 8.0, 0.0, 0.0, 0.0, 0.0, None), 2: (0, 11.0, 0.4, 0.0, 0.0, 0.0, None)},
                       ego_speed_mps=0.0)
        f.gt_valid[0, 1 - m] = False
        return lamp_targets(f)
    both, near, far = lamp_targets(frame), alone(0), alone(1)
    assert frame.gt_cues[0, 0, INDICATOR] != frame.gt_cues[0, 1, INDICATOR]
    assert both.known.equal(near.known | far.known)
    overlap = near.known & far.known
    assert overlap.any() and both.classes[overlap].equal(near.classes[overlap])
    only_far = far.known & ~near.known
    assert both.classes[only_far].equal(far.classes[only_far])
    # no cue known (real nuScenes) or not annotated: no target at all
    frame.gt_cues_valid[:] = False
    assert not lamp_targets(frame).known.any()
    frame = lamp_frame()
    frame.gt_valid[:] = False
    assert not lamp_targets(frame).known.any()


def test_lamp_loss_by_hand_is_the_class_weighted_mean_per_attribute():
    logits = torch.zeros(1, 1, NUM_CUE_LOGITS, 1, 3)
    logits[0, 0, 1, 0, 0] = 2.0  # cell 0: indicator "left" favoured
    logits[0, 0, 4, 0, 1] = -1.0  # cell 1: brake "off" disfavoured
    classes = torch.zeros(1, 1, 3, 1, 3, dtype=torch.long)
    known = torch.zeros(1, 1, 3, 1, 3, dtype=torch.bool)
    classes[0, 0, INDICATOR, 0, 0], known[0, 0, INDICATOR, 0, :2] = 1, True  # cell 0 left, cell 1 none
    classes[0, 0, BRAKE, 0, 1], known[0, 0, BRAKE, 0, 1] = 0, True  # cell 1 brake off
    weights = [torch.tensor([1.0, 4.0, 4.0, 8.0]), torch.tensor([1.0, 3.0]), torch.ones(3)]
    loss = lamp_cue_loss(logits, LampCueTargets(classes, known), weights)
    ce_left = -math.log(math.exp(2) / (math.exp(2) + 3))  # cell 0: logits (0, 2, 0, 0), class 1
    ce_none = -math.log(1 / 4)  # cell 1: all logits 0
    indicator = (4 * ce_left + 1 * ce_none) / (4 + 1)
    brake = -math.log(math.exp(-1) / (math.exp(-1) + 1))  # one cell: logits (-1, 0), class 0
    assert loss.item() == pytest.approx(indicator + brake, rel=1e-6)


def test_the_lamp_map_is_a_linear_read_of_the_features_and_needs_the_image_head():
    head = ImageAuxHead(8, 2, hidden=4, lamp_target=True)
    features, rays = torch.randn(1, 2, 8, 3, 5), torch.randn(1, 2, 3, 3, 5)
    out = head(features, rays)
    assert out.lamp.shape == (1, 2, NUM_CUE_LOGITS, 3, 5)
    by_hand = torch.einsum("kc,bnchw->bnkhw", head.lamp_cue.weight[:, :, 0, 0], features)
    assert torch.allclose(out.lamp, by_hand + head.lamp_cue.bias.view(1, 1, -1, 1, 1), atol=1e-5)
    assert ImageAuxHead(8, 2, hidden=4)(features, rays).lamp is None
    with pytest.raises(ValueError, match="lamp_target needs image_aux"):
        HeadConfig(image_aux=False, lamp_target=True)
