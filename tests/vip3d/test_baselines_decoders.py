"""Goal-based (TNT) and heatmap (HOME) trajectory decoders on the model's decoder interface."""
import math

import pytest
import torch

from vip3d.config import PredictionConfig, PredictionFrame
from vip3d.model.decoders.base import AgentContext, TrajectoryTarget, to_ego
from vip3d.model.decoders.goal import GoalDecoder, GoalDecoderConfig, greedy_nms, last_valid_point
from vip3d.model.decoders.heatmap import HeatmapDecoder, HeatmapDecoderConfig, goal_grid


def test_greedy_nms_by_hand():
    pts = torch.tensor([[[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [10.0, 0.0]]]])
    scores = torch.tensor([[[0.9, 0.8, 0.7, 0.1]]])
    p, s = greedy_nms(pts, scores, 3, 2.0)
    assert p[0, 0].tolist() == [[0.0, 0.0], [5.0, 0.0], [10.0, 0.0]]
    assert s[0, 0].tolist() == pytest.approx([0.9, 0.7, 0.1])
    p, _ = greedy_nms(pts, scores, 4, 2.0)  # only 3 survive: the best suppressed one fills in
    assert p[0, 0, 3].tolist() == [1.0, 0.0]


def test_last_valid_point_and_grid():
    fut = torch.tensor([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]])
    assert last_valid_point(fut, torch.tensor([[True, True, False]])).tolist() == [[2.0, 0.0]]
    grid = goal_grid(HeatmapDecoderConfig(resolution_m=2.0, half_size_m=4.0))
    assert grid.shape == (25, 2) and grid[0].tolist() == [-4.0, -4.0] and [0.0, 0.0] in grid.tolist()


def _ctx(q=2, c=16, yaw=math.pi / 2):
    torch.manual_seed(0)
    feats = torch.randn(1, q, c)
    polylines = torch.zeros(1, 2, 3, 8)
    polylines[0, 0, :, 0] = torch.tensor([5.0, 10.0, 15.0])  # a lane ahead along ego x
    return AgentContext(feats, torch.tensor([[[2.0, 3.0]] * q]), torch.full((1, q), yaw),
                        torch.zeros(1, 1, c), torch.ones(1, 1, dtype=torch.bool), polylines,
                        torch.tensor([[[True] * 3, [False] * 3]]))


@pytest.mark.parametrize("make", [
    lambda cfg: GoalDecoder(cfg, GoalDecoderConfig(num_random=64)),
    lambda cfg: HeatmapDecoder(cfg, HeatmapDecoderConfig(resolution_m=4.0, half_size_m=40.0)),
])
def test_decoders_fit_one_agent_and_return_ego_trajectories(make):
    torch.set_num_threads(1)
    cfg = PredictionConfig(hidden_dim=16, num_modes=3, future_steps=4, frame=PredictionFrame.ALLOCENTRIC)
    dec = make(cfg)
    ctx = _ctx()
    out = dec(ctx)
    assert out.trajectories.shape == (1, 2, 3, 4, 2) and out.mode_logits.shape == (1, 2, 3)
    torch.testing.assert_close(out.trajectories, to_ego(out.local, ctx.centre_xy, ctx.yaw, cfg.frame))
    # agent 0 (heading +y from (2, 3)) drives 20 m ahead in 4 steps
    fut = torch.tensor([[[2.0, 8.0], [2.0, 13.0], [2.0, 18.0], [2.0, 23.0]]])
    target = TrajectoryTarget(torch.tensor([0]), torch.tensor([0]), fut, torch.tensor([[True, True, True, True]]),
                              ctx.centre_xy[0, :1], ctx.yaw[0, :1])
    opt = torch.optim.Adam(dec.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        terms = dec.loss(dec(ctx), target)
        loss = sum(terms.values())
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.5 * first
    with torch.no_grad():
        out = dec(ctx)
    final = out.trajectories[0, 0, :, -1]  # (K, 2) ego
    assert float(torch.linalg.norm(final - fut[0, -1], dim=-1).min()) < 2.0


def test_no_valid_future_gives_zero_losses():
    cfg = PredictionConfig(hidden_dim=16, num_modes=2, future_steps=3)
    dec = GoalDecoder(cfg, GoalDecoderConfig(num_random=16))
    ctx = _ctx()
    target = TrajectoryTarget(torch.tensor([0]), torch.tensor([1]), torch.zeros(1, 3, 2),
                              torch.zeros(1, 3, dtype=torch.bool), torch.zeros(1, 2), torch.zeros(1))
    assert all(float(v) == 0.0 for v in dec.loss(dec(ctx), target).values())


@pytest.mark.parametrize("kind", ["goal", "heatmap"])
def test_decoders_train_inside_vip3d(tmp_path, kind):
    """The decoders in the full model: one clip's loss is finite and reaches the agent queries."""
    import sys
    from dataclasses import replace
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from fake_nuscenes import make_fake_nuscenes

    from vip3d.config import CPU_TINY
    from vip3d.criterion import build_criterion
    from vip3d.data.dataset import ClipDataset
    from vip3d.model import build_model

    torch.set_num_threads(1)
    root = make_fake_nuscenes(tmp_path / "ds", num_scenes=1)
    cfg = CPU_TINY
    torch.manual_seed(0)
    model = build_model(cfg.model)
    # built directly: vip3d/model/decoders/__init__.py's build_decoder does not list these kinds yet
    pcfg = cfg.model.prediction
    model.decoder = (GoalDecoder(pcfg, GoalDecoderConfig(num_random=32)) if kind == "goal"
                     else HeatmapDecoder(pcfg, HeatmapDecoderConfig(resolution_m=8.0, half_size_m=40.0)))
    criterion = build_criterion(cfg.train.loss, model)
    clip = ClipDataset(root, "train", replace(cfg.data, augment=False))[0]
    loss = criterion(model, clip)
    assert torch.isfinite(loss.total)
    assert any(k.startswith("traj_") and k not in ("traj_reg", "traj_mode") for k in loss.terms)
    loss.total.backward()
    assert model.agent_proj[0].weight.grad is not None and model.agent_proj[0].weight.grad.abs().sum() > 0


@pytest.mark.parametrize("kind", ["regression", "goal", "heatmap"])
def test_decoding_only_the_selected_queries_gives_their_outputs_losses_and_gradients(kind):
    """Training and inference run the decoder on the queries they need (AgentContext.select: the
    matched / reported ones as frames of one query each) instead of all Q: the same trajectories,
    loss terms and gradients as decoding all and indexing, and no agent at all gives zero terms."""
    from vip3d.model.decoders import RegressionDecoder
    torch.manual_seed(0)
    cfg = PredictionConfig(hidden_dim=16, num_modes=3, future_steps=4)
    dec = {"regression": lambda: RegressionDecoder(cfg),
           "goal": lambda: GoalDecoder(cfg, GoalDecoderConfig(num_random=32)),
           "heatmap": lambda: HeatmapDecoder(cfg, HeatmapDecoderConfig(resolution_m=4.0, half_size_m=20.0))}[kind]()
    b, q, c = 2, 5, cfg.hidden_dim
    polylines = torch.randn(b, 3, 4, 8) * 10.0  # each frame its own map
    ctx = AgentContext(torch.randn(b, q, c, requires_grad=True), torch.randn(b, q, 2) * 5.0, torch.randn(b, q),
                       torch.randn(b, 3, c), torch.ones(b, 3, dtype=torch.bool), polylines,
                       torch.rand(b, 3, 4) > 0.3)
    bi, qi = torch.tensor([1, 0, 1, 0]), torch.tensor([4, 0, 1, 3])
    a = len(bi)
    future = torch.randn(a, 4, 2) * 5.0
    valid = torch.tensor([[True] * 4, [True, True, False, False], [True, False, False, False], [True] * 4])
    pose = ctx.centre_xy[bi, qi], ctx.yaw[bi, qi]

    full = dec(ctx)
    terms_full = dec.loss(full, TrajectoryTarget(bi, qi, future, valid, *pose))
    grad_full = torch.autograd.grad(sum(terms_full.values()), ctx.features)[0]
    sub = dec(ctx.select(bi, qi))
    ai = torch.arange(a)
    terms_sub = dec.loss(sub, TrajectoryTarget(ai, torch.zeros_like(ai), future, valid, *pose))
    grad_sub = torch.autograd.grad(sum(terms_sub.values()), ctx.features)[0]

    assert sub.trajectories.shape == (a, 1, 3, 4, 2)
    assert torch.allclose(sub.trajectories[:, 0], full.trajectories[bi, qi], atol=1e-5)
    assert torch.allclose(sub.mode_logits[:, 0], full.mode_logits[bi, qi], atol=1e-5)
    assert terms_sub.keys() == terms_full.keys()
    for name in terms_full:
        assert torch.allclose(terms_sub[name], terms_full[name], rtol=1e-5, atol=1e-6), name
    assert grad_full.abs().sum() > 0 and torch.allclose(grad_sub, grad_full, rtol=1e-4, atol=1e-6)
    assert grad_sub[0, 1].abs().sum() == 0  # a query not selected gets no gradient

    none = torch.zeros(0, dtype=torch.long)
    empty = dec(ctx.select(none, none))
    assert empty.trajectories.shape == (0, 1, 3, 4, 2)
    zero = dec.loss(empty, TrajectoryTarget(none, none, future[:0], valid[:0], pose[0][:0], pose[1][:0]))
    assert zero.keys() == terms_full.keys() and all(float(v) == 0.0 for v in zero.values())


def test_decoder_configs_come_from_the_config_file(tmp_path):
    """model.prediction.goal / .heatmap reach the decoders build_model wires in."""
    from vip3d.config import CPU_TINY, load_config
    from vip3d.model import build_model

    path = tmp_path / "goal.toml"
    path.write_text('[model.prediction]\ndecoder = "goal"\n[model.prediction.goal]\nnum_random = 40\nradius_m = 30.0\n')
    goal = build_model(load_config(path, CPU_TINY).model).decoder
    assert goal.random_goals.shape == (40, 2) and float(goal.random_goals.norm(dim=-1).max()) <= 30.0
    path.write_text('[model.prediction]\ndecoder = "heatmap"\n[model.prediction.heatmap]\nresolution_m = 5.0\n'
                    'half_size_m = 10.0\n')
    heat = build_model(load_config(path, CPU_TINY).model).decoder
    assert heat.grid.shape == (25, 2)  # (2 * 10 / 5 + 1) ** 2 points
