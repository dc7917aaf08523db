"""Overfitting one clip with cpu-tiny: the loss falls and every agent's centre is found."""
import pytest
import torch
from vip3d_synthetic import make_clip

from vip3d.config import CPU_TINY
from vip3d.criterion import build_criterion
from vip3d.model import build_model


def _fit(steps: int, lr: float = 2e-3):
    torch.manual_seed(0)
    model = build_model(CPU_TINY.model)
    crit = build_criterion(CPU_TINY.train.loss, model)
    clip = make_clip(0, 3)
    opt = torch.optim.AdamW(model.parameters(), lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / 20))
    losses = []
    for _ in range(steps):
        loss = crit(model, clip)
        opt.zero_grad()
        loss.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        sched.step()
        losses.append(loss.total.item())
    return model, crit, clip, losses


def _centre_errors(model, crit, clip):
    with torch.no_grad():
        results = model.forward_clip(clip, crit.assign)
    errors = []
    for (out, a), frame in zip(results, clip.frames):
        bi, qi = torch.nonzero(a.matched, as_tuple=True)
        gt = frame.gt_boxes[bi, a.target_index[bi, qi], :2]
        errors += (out.codes[-1][bi, qi, :2] - gt).norm(dim=-1).tolist()
    return errors


def test_overfit_fast_variant():
    _, _, _, losses = _fit(40)
    assert losses[-1] < 0.5 * losses[0]


@pytest.mark.slow
def test_overfit_one_clip_loss_down_90_percent_and_centres_within_1m():
    model, crit, clip, losses = _fit(400)
    assert min(losses[-10:]) <= 0.1 * losses[0]
    errors = _centre_errors(model, crit, clip)
    assert len(errors) == 3 + 3 + 2  # every ground-truth agent of every frame is held by a query
    assert max(errors) < 1.0
