"""End to end (the paper's claim): the trajectory loss alone reaches the image backbone's first conv,
through the tracked queries, across frames."""
import torch
from vip3d_synthetic import make_clip

from vip3d.config import CPU_TINY
from vip3d.criterion import build_criterion
from vip3d.model import build_model


def test_trajectory_loss_reaches_first_conv_through_tracked_queries():
    torch.manual_seed(0)
    model = build_model(CPU_TINY.model)
    crit = build_criterion(CPU_TINY.train.loss, model)
    clip = make_clip(0, 3)
    clip.frames[0].images.requires_grad_(True)  # frame 0's pixels reach frame 2 only via carried queries
    results = model.forward_clip(clip, crit.assign)
    out, a = results[-1]
    tracked = a.matched.clone()
    tracked[:, out.num_track_slots:] = False  # supervise only the queries carried from earlier frames
    assert tracked.sum() == 2  # instances 3 and 7 (9 left the scene)
    a.matched = tracked
    terms = crit.loss_traj(out, clip.frames[-1], a)
    loss = terms["traj_reg"] + terms["traj_mode"]
    loss.backward()
    grad = model.backbone.first_conv.weight.grad
    assert grad is not None and grad.abs().sum() > 0
    assert clip.frames[0].images.grad.abs().sum() > 0  # ... and the gradient crossed two frames
    # the box / class branches got nothing from the trajectory loss
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.head.cls_branches.parameters())


def test_frame_heading_motion_gives_the_decoder_the_motion_yaw_and_leaves_the_boxes(monkeypatch):
    """PredictionConfig.frame_heading MOTION: the decoder's frame is track_rules.motion_yaw's (its own
    test: tests/vip3d/model/test_model_tracker.py; an untrained model's tracks stand still in the
    world, so here it is replaced by one that turns every track slot 0.5 rad), the detection slots keep
    the box's yaw, and the same weights give the same boxes in every frame (the frame is the decoder's alone)."""
    from dataclasses import replace

    import vip3d.model.vip3d as vip3d_module
    from vip3d.config import FrameHeading

    def turned(state, centre, box_yaw, T_global_ego, timestamp_s):
        qt = state.num_slots
        return torch.cat([box_yaw[:, :qt] + 0.5, box_yaw[:, qt:]], dim=1)

    monkeypatch.setattr(vip3d_module, "motion_yaw", turned)
    runs = {}
    for heading in FrameHeading:
        torch.manual_seed(0)
        cfg = replace(CPU_TINY.model, prediction=replace(CPU_TINY.model.prediction, frame_heading=heading))
        model = build_model(cfg).eval()
        crit = build_criterion(CPU_TINY.train.loss, model)
        with torch.no_grad():
            runs[heading] = model.forward_clip(make_clip(0, 3), crit.assign)
    box, motion = runs[FrameHeading.BOX], runs[FrameHeading.MOTION]
    for (ob, _), (om, _) in zip(box, motion):
        assert torch.equal(ob.codes, om.codes) and torch.equal(ob.logits, om.logits)
        qt = om.num_track_slots
        assert torch.equal(om.agent_yaw[:, qt:], ob.agent_yaw[:, qt:])  # newborns: the box's yaw
        assert torch.allclose(om.agent_yaw[:, :qt], ob.agent_yaw[:, :qt] + 0.5)
    out_b, out_m = box[-1][0], motion[-1][0]
    qt = out_m.num_track_slots
    assert qt > 0
    with torch.no_grad():  # the decoder predicts in that frame: the track slots' ego-frame trajectories move
        moved = (model.decoder(out_b.agents).trajectories - model.decoder(out_m.agents).trajectories).abs()
    assert moved[:, :qt].amax() > 1e-3 and moved[:, qt:].amax() < 1e-6
