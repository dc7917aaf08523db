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
