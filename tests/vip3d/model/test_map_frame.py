"""MapConfig.frame AGENT: each decoded agent reads its nearest polylines in its own frame.

Hand-computed selections and coordinates of ``agent_frame_polylines``; the invariance that is the
point of it (the whole scene moved and turned under the ego: the same agent features and the same
trajectories in the agent's frame, where the ego-frame map gives other ones); the agent sees only its
own neighbourhood; and the trajectory loss trains the map encoder through it, end to end.
"""
import math
from dataclasses import replace

import pytest
import torch
from vip3d_synthetic import make_clip

from vip3d.config import CPU_TINY, MapFrame, apply_set, from_dict, to_dict
from vip3d.criterion import build_criterion
from vip3d.data.maps import MAP_FEATURES
from vip3d.model import build_model
from vip3d.model.decoders.base import AgentContext
from vip3d.model.map_encoder import agent_frame_polylines

F = len(MAP_FEATURES)


def polyline(points, kind: int = 0) -> torch.Tensor:
    """(S, F) vectors through ``points`` [m, ego], of one-hot ``kind``."""
    p = torch.tensor(points, dtype=torch.float32)
    v = torch.zeros(len(p) - 1, F)
    v[:, 0:2], v[:, 2:4], v[:, 4 + kind] = p[:-1], p[1:], 1.0
    return v


def test_agent_frame_polylines_keeps_the_nearest_in_the_agents_frame():
    # agent at (10, 0) heading +y (yaw pi/2): ego (10, 5) is 5 m ahead of it, ego (6, 0) 4 m to its left
    ahead = polyline([[10.0, 5.0], [10.0, 6.0], [10.0, 7.0]])
    left = polyline([[6.0, 0.0], [5.0, 0.0], [4.0, 0.0]], kind=2)
    far = polyline([[60.0, 0.0], [61.0, 0.0], [62.0, 0.0]])
    maps = torch.stack([ahead, far, left])[None]  # (1, P=3, S=2, F)
    valid = torch.ones(1, 3, 2, dtype=torch.bool)
    centre, yaw = torch.tensor([[10.0, 0.0]]), torch.tensor([math.pi / 2])
    local, local_valid = agent_frame_polylines(maps, valid, centre, yaw, k=4, radius_m=30.0)
    assert local.shape == (1, 4, 2, F) and local_valid.shape == (1, 4, 2)
    # nearest first: the crosswalk on the left (4 m), then the lane ahead (5 m); the far one (50 m) out
    assert local_valid[0].all(dim=1).tolist() == [True, True, False, False]
    torch.testing.assert_close(local[0, 0, :, :4], torch.tensor([[0.0, 4.0, 0.0, 5.0], [0.0, 5.0, 0.0, 6.0]]),
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(local[0, 1, :, :4], torch.tensor([[5.0, 0.0, 6.0, 0.0], [6.0, 0.0, 7.0, 0.0]]),
                               atol=1e-5, rtol=0)
    assert local[0, 0, 0, 4 + 2] == 1 and local[0, 1, 0, 4] == 1  # the kinds travel with their polylines
    assert local[0, 1, :, MAP_FEATURES.index("polyline_id")].tolist() == [1.0, 1.0]
    assert local[0, 2:].abs().sum() == 0  # dropped / padded slots hold nothing
    # an invalid vector does not count for the distance: the lane's first vector off, it is 6 m away
    valid[0, 0, 0] = False
    _, v = agent_frame_polylines(maps, valid, centre, yaw, k=1, radius_m=5.5)
    assert v[0, 0].tolist() == [True, True] and torch.equal(_[0, 0, 0, 4:7], torch.tensor([0.0, 0.0, 1.0]))
    _, v = agent_frame_polylines(maps, valid, centre, yaw, k=3, radius_m=3.0)
    assert not v.any()  # nothing within 3 m


def _tiny(frame: MapFrame):
    cfg = replace(CPU_TINY.model, map=replace(CPU_TINY.model.map, frame=frame))
    torch.manual_seed(0)
    return build_model(cfg).eval()


def _moved(ctx: AgentContext, theta: float, shift: tuple[float, float]) -> AgentContext:
    """The scene turned by ``theta`` about the ego origin and shifted: map and agents alike."""
    c, s = math.cos(theta), math.sin(theta)
    R = torch.tensor([[c, -s], [s, c]])
    t = torch.tensor(shift)
    poly = ctx.map_polylines.clone()
    for sl in (slice(0, 2), slice(2, 4)):
        poly[..., sl] = (poly[..., sl] @ R.T + t) * ctx.map_vector_valid[..., None]
    return replace(ctx, centre_xy=ctx.centre_xy @ R.T + t, yaw=ctx.yaw + theta, map_polylines=poly)


def _scene(c: int) -> AgentContext:
    frame = make_clip(0, 1).frames[0]
    torch.manual_seed(1)
    q = 3
    return AgentContext(torch.randn(1, q, c), torch.tensor([[[12.0, 0.5], [20.0, -6.0], [-8.0, 5.0]]]),
                        torch.tensor([[0.0, math.pi / 2, 0.3]]), torch.zeros(1, 0, c), torch.zeros(1, 0, dtype=torch.bool),
                        frame.map_polylines, frame.map_valid)


def test_agent_frame_map_is_invariant_to_where_the_scene_lies_around_the_ego():
    model = _tiny(MapFrame.AGENT)
    ctx = _scene(model.cfg.prediction.hidden_dim)
    moved = _moved(ctx, theta=0.8, shift=(7.0, -3.0))
    bi, qi = torch.zeros(3, dtype=torch.long), torch.arange(3)
    with torch.no_grad():
        a, b = model.agent_context(ctx, bi, qi), model.agent_context(moved, bi, qi)
        ta, tb = model.decoder(a), model.decoder(b)
    assert a.map_valid[:, :-1].any()  # the agents did read lanes (the last token is the no-map one)
    torch.testing.assert_close(a.features, b.features, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(ta.local, tb.local, atol=1e-4, rtol=1e-4)
    # the same trajectories, moved with the scene
    c, s = math.cos(0.8), math.sin(0.8)
    R = torch.tensor([[c, -s], [s, c]])
    torch.testing.assert_close(ta.trajectories @ R.T + torch.tensor([7.0, -3.0]), tb.trajectories, atol=1e-3, rtol=1e-4)

    # the ego-frame map (the same weights) sees the move: its features change
    ego = model
    with torch.no_grad():
        def ego_features(x: AgentContext) -> torch.Tensor:
            feat, valid = ego.map_encoder(x.map_polylines, x.map_vector_valid)
            return ego.agent_map(x.features, x.centre_xy, x.yaw, feat, valid)
        assert (ego_features(ctx) - ego_features(moved)).abs().max() > 1e-2


def test_an_agent_reads_only_the_polylines_near_it():
    model = _tiny(MapFrame.AGENT)
    ctx = _scene(model.cfg.prediction.hidden_dim)
    # the synthetic lanes run along ego x at y = 0 and 3.5 m from x = -20 to 20 m (make_frame); an agent off
    # them, beyond agent_radius_m, reads none, and its feature is the same with and without the lanes
    far = replace(ctx, centre_xy=torch.tensor([[[12.0, 0.5], [20.0, -6.0], [0.0, 45.0]]]))
    no_lanes = replace(far, map_vector_valid=torch.zeros_like(far.map_vector_valid),
                       map_polylines=torch.zeros_like(far.map_polylines))
    bi, qi = torch.zeros(3, dtype=torch.long), torch.arange(3)
    with torch.no_grad():
        with_map, without = model.agent_context(far, bi, qi), model.agent_context(no_lanes, bi, qi)
    assert with_map.map_valid[2, :-1].sum() == 0 and with_map.map_valid[0, :-1].sum() > 0
    torch.testing.assert_close(with_map.features[2], without.features[2])
    assert (with_map.features[0] - without.features[0]).abs().max() > 1e-3  # the near agent does read them


def test_agent_frame_map_is_trained_by_the_trajectory_loss_end_to_end():
    model = _tiny(MapFrame.AGENT).train()
    crit = build_criterion(CPU_TINY.train.loss, model)
    clip = make_clip(0, 3)
    results = model.forward_clip(clip, crit.assign)
    out, a = results[-1]
    assert out.agents.map_features.shape[1] == 0  # nothing encoded for the queries that are not decoded
    terms = crit.loss_traj(out, clip.frames[-1], a)
    (terms["traj_reg"] + terms["traj_mode"]).backward()
    assert model.map_encoder.subgraph[0].mlp[0].weight.grad.abs().sum() > 0
    assert model.agent_map.attn.in_proj_weight.grad.abs().sum() > 0
    assert model.backbone.first_conv.weight.grad.abs().sum() > 0
    # inference decodes the same agents the same way
    model.eval()
    bi, qi = torch.nonzero(a.matched, as_tuple=True)
    with torch.no_grad():
        traj, logits = model.trajectories(out, bi, qi)
        ref = model.decoder(model.agent_context(out.agents, bi, qi))
    torch.testing.assert_close(traj, ref.trajectories[:, 0])
    # a frame with no agent to decode (none matched in training, none reported at inference)
    none = torch.zeros(0, dtype=torch.long)
    with torch.no_grad():
        traj, logits = model.trajectories(out, none, none)
    assert traj.shape == (0, model.cfg.prediction.num_modes, model.cfg.prediction.future_steps, 2)
    assert logits.shape == (0, model.cfg.prediction.num_modes)


def test_map_frame_is_a_config_field():
    cfg = apply_set(CPU_TINY, ["model.map.frame=agent", "model.map.agent_polylines=8"])
    assert cfg.model.map.frame is MapFrame.AGENT and cfg.model.map.agent_polylines == 8
    assert from_dict(to_dict(cfg)).model.map == cfg.model.map
    assert CPU_TINY.model.map.frame is MapFrame.EGO  # what every checkpoint before the field was trained with
    with pytest.raises(ValueError, match="agent_radius_m"):
        replace(CPU_TINY.model.map, agent_radius_m=0.0)
