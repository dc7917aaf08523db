"""Trajectory decoders: frames (allocentric / egocentric) and the min-of-K loss, by hand."""
import math

import torch

from vip3d.config import PredictionConfig, PredictionFrame
from vip3d.model.decoders import RegressionDecoder, TrajectoryOutput, TrajectoryTarget
from vip3d.model.decoders.base import AgentContext, to_agent, to_ego


def test_allocentric_and_egocentric_frames():
    centre, yaw = torch.tensor([[10.0, 5.0]]), torch.tensor([math.pi / 2])
    local = torch.tensor([[[[1.0, 0.0], [2.0, -1.0]]]])  # (1, K=1, T=2, 2)
    # allocentric: x along the agent's heading (ego +y here), y to its left (ego -x)
    ego = to_ego(local, centre, yaw, PredictionFrame.ALLOCENTRIC)
    assert torch.allclose(ego, torch.tensor([[[[10.0, 6.0], [11.0, 7.0]]]]), atol=1e-6)
    assert torch.allclose(to_ego(local, centre, yaw, PredictionFrame.EGOCENTRIC), local + centre[:, None, None])
    back = to_agent(ego[:, 0], centre, yaw, PredictionFrame.ALLOCENTRIC)
    assert torch.allclose(back, local[:, 0], atol=1e-6)


def test_min_of_k_loss_trains_only_the_closest_mode():
    dec = RegressionDecoder(PredictionConfig(hidden_dim=8, num_modes=2, future_steps=3))
    gt = torch.tensor([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]])  # (A=1, T, 2), ego = agent frame (yaw 0, origin)
    local = torch.stack([gt[0] + 10.0, gt[0] + torch.tensor([0.0, 0.5])])[None, None]  # mode 1 is closer
    out = TrajectoryOutput(local.clone(), torch.zeros(1, 1, 2), local)
    valid = torch.tensor([[True, True, False]])  # the last step is unknown
    target = TrajectoryTarget(torch.tensor([0]), torch.tensor([0]), gt, valid, torch.zeros(1, 2), torch.zeros(1))
    terms = dec.loss(out, target)
    # smooth L1 of a 0.5 m offset in y: 0.5 * 0.5^2 = 0.125 per valid step, mean over the 2 steps
    assert abs(terms["reg"].item() - 0.125) < 1e-6
    assert abs(terms["mode"].item() - math.log(2)) < 1e-6  # uniform logits, target mode 1


def test_regression_decoder_integrates_steps_in_the_agent_frame():
    dec = RegressionDecoder(PredictionConfig(hidden_dim=8, num_modes=3, future_steps=12))
    last = dec.traj_mlp[-1]
    torch.nn.init.zeros_(last.weight)
    with torch.no_grad():
        last.bias.copy_(torch.tensor([1.0, 0.0]).repeat(3 * 12))  # every step: 1 m forward
    ctx = AgentContext(torch.randn(1, 1, 8), torch.tensor([[[10.0, 5.0]]]), torch.tensor([[math.pi / 2]]),
                       torch.zeros(1, 1, 8), torch.ones(1, 1, dtype=torch.bool), torch.zeros(1, 1, 10, 8),
                       torch.ones(1, 1, 10, dtype=torch.bool))
    out = dec(ctx)
    assert out.trajectories.shape == (1, 1, 3, 12, 2) and out.mode_logits.shape == (1, 1, 3)
    # heading +y: positions (10, 5 + t) for t = 1 .. 12
    expected = torch.stack([torch.full((12,), 10.0), 5.0 + torch.arange(1.0, 13.0)], dim=-1)
    assert torch.allclose(out.trajectories[0, 0], expected.expand(3, 12, 2), atol=1e-5)
