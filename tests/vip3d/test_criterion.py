"""Criterion: tracklet-aware assignment (keep / free / newborn), focal and box terms by hand."""
import math
import sys
from pathlib import Path

import torch

torch.set_num_threads(1)  # shared 2-core machine: one thread is faster than two spinning

sys.path.insert(0, str(Path(__file__).resolve().parent / "model"))

from vip3d_synthetic import make_clip, make_frame  # noqa: E402

import vip3d.criterion as criterion_module  # noqa: E402
from vip3d.config import CPU_TINY, LossConfig  # noqa: E402
from vip3d.criterion import BOX_CODE_WEIGHTS, build_criterion  # noqa: E402
from vip3d.model import FrameOutput, build_model  # noqa: E402
from vip3d.model.boxes import encode_boxes  # noqa: E402
from vip3d.model.decoders.base import AgentContext  # noqa: E402


def _output(xs, num_tracks, c=CPU_TINY.model.prediction.hidden_dim):
    """A FrameOutput whose queries sit at x = xs (logits 0, one layer)."""
    q = len(xs)
    codes = torch.zeros(1, 1, q, 10)
    codes[..., 0] = torch.tensor(xs)
    codes[..., 3:6] = math.log(1.0)
    codes[..., 7] = 1.0
    agents = AgentContext(torch.zeros(1, q, c), torch.zeros(1, q, 2), torch.zeros(1, q), torch.zeros(1, 1, c),
                          torch.ones(1, 1, dtype=torch.bool), torch.zeros(1, 1, 2, 8), torch.ones(1, 1, 2, dtype=torch.bool))
    return FrameOutput(torch.zeros(1, 1, q, 2), codes, torch.zeros(1, q, 8), torch.ones(1, q, dtype=torch.bool),
                       num_tracks, agents)


def _criterion():
    model = build_model(CPU_TINY.model)
    return build_criterion(LossConfig(aux_layers=False), model), model


def _two_agents_and_tracks(model, held: list[int]):
    """A frame with agents 7 (x = 19 m, gt row 0) and 3 (x = 5 m, row 1), and a track state whose
    slots hold the instances ``held``."""
    agents = {7: (0, 19.0, 0.0, 0.0, 0.0, 0.0, None), 3: (0, 5.0, 0.0, 0.0, 0.0, 0.0, None)}
    frame = make_frame(0, agents=agents, ego_speed_mps=0.0)
    state = model.tracker.initial_state(1, torch.device("cpu"))
    state.valid = torch.ones(1, len(held), dtype=torch.bool)
    state.assigned = torch.ones(1, len(held), dtype=torch.bool)
    state.instance = torch.tensor([held])
    return frame, state


def test_keep_free_and_newborn_assignment_with_hand_losses():
    crit, model = _criterion()
    frame, state = _two_agents_and_tracks(model, [3, 9])  # slot 0 holds 3 (present), slot 1 holds 9 (gone)
    # slot 0 sits far from its agent, slot 1 exactly on the new agent 7: neither changes the assignment
    out = _output([100.0, 19.0, 0.0, 20.0, 40.0], num_tracks=2)
    a = crit.assign(out, frame, state)
    assert a.matched.tolist() == [[True, False, False, True, False]]
    assert a.target_index[0, 0].item() == 1 and a.target_index[0, 3].item() == 0
    assert a.instance[0, 0].item() == 3 and a.instance[0, 3].item() == 7
    assert a.freed.tolist() == [[False, True, False, False, False]]
    assert a.newborn.tolist() == [[False, False, False, True, False]]
    # focal loss, all logits 0 (p = 1/2): positives 0.25 * 0.25 ln 2, negatives 0.75 * 0.25 ln 2,
    # 2 positive + 8 negative entries over 5 queries x 2 classes, normalised by 2 matched queries
    expected_cls = (2 * 0.0625 + 8 * 0.1875) * math.log(2) / 2
    assert abs(crit.loss_cls(out.logits[-1], out, frame, a).item() - expected_cls) < 1e-5
    # box L1 (weights 1 ... 1, 0.2, 0.2): slot 0 vs agent 3: |100 - 5| + |0 - 0.8| + log-size and
    # velocity terms; newborn vs agent 7: |20 - 19| + ...; computed from the codes directly
    gt = encode_boxes(frame.gt_boxes[0, [1, 0]])
    pred = out.codes[0, 0, [0, 3]]
    w = torch.tensor(BOX_CODE_WEIGHTS)
    assert abs(crit.loss_box(out.codes[-1], frame, a).item() - float(((pred - gt).abs() * w).sum() / 2)) < 1e-4


def test_empty_frame_supervises_everything_as_background():
    crit, model = _criterion()
    frame = make_frame(0, agents={})
    out = _output([0.0, 1.0, 2.0], num_tracks=0)
    a = crit.assign(out, frame, model.tracker.initial_state(1, torch.device("cpu")))
    assert not a.matched.any()
    # no positives: 6 negative entries, normaliser clamped to 1
    assert abs(crit.loss_cls(out.logits[-1], out, frame, a).item() - 6 * 0.1875 * math.log(2)) < 1e-5
    assert crit.loss_box(out.codes[-1], frame, a).item() == 0.0


def test_tracks_keep_their_agent_across_frames_and_disappeared_are_freed():
    torch.manual_seed(0)
    crit, model = _criterion()
    clip = make_clip(0, 3)  # instances 3 and 7 in all frames, 9 in frames 0 and 1 only
    log = []

    def recording_assigner(out, frame, state):
        a = crit.assign(out, frame, state)
        log.append((out.num_track_slots, state.instance[state.valid].tolist(), a))
        return a

    model.forward_clip(clip, recording_assigner)
    (qt0, held0, a0), (qt1, held1, a1), (qt2, held2, a2) = log
    assert qt0 == 0 and a0.newborn.sum() == 3  # everything is new in the first frame
    assert sorted(held1) == sorted(a0.instance[a0.matched].tolist()) == [3, 7, 9]
    # frame 1: the three track queries keep their agents; no newborn, no detection query matched
    assert a1.matched[0, :qt1].all() and a1.newborn.sum() == 0 and not a1.matched[0, qt1:].any()
    assert a1.instance[0, :qt1].tolist() == held1
    # frame 2: the query of instance 9 is freed (supervised as empty), the others keep theirs
    slot9 = held2.index(9)
    assert a2.freed[0, slot9] and not a2.matched[0, slot9]
    kept = [i for i in range(qt2) if i != slot9]
    assert a2.matched[0, kept].all() and a2.instance[0, kept].tolist() == [h for h in held2 if h != 9]
    assert a2.newborn.sum() == 0


def test_auxiliary_layers_match_newborns_with_their_own_outputs(monkeypatch):
    """Layer 0 and layer 1 disagree on which detection query sits on the new agent: each layer is
    supervised with its own Hungarian matching, while the track query keeps its agent in both."""
    crit, model = _criterion()
    frame, state = _two_agents_and_tracks(model, [3])
    last = _output([5.0, 19.0, 60.0], num_tracks=1)  # last layer: detection query 1 on agent 7
    first = _output([5.0, 60.0, 19.0], num_tracks=1)  # first layer: detection query 2 on agent 7
    out = FrameOutput(torch.cat([first.logits, last.logits]), torch.cat([first.codes, last.codes]), last.query,
                      last.valid, 1, last.agents)
    a = crit.assign(out, frame, state)
    assert a.matched.tolist() == [[True, True, False]]
    a0 = crit.layer_assignment(out, frame, a, 0)
    assert a0.matched.tolist() == [[True, False, True]]
    assert a0.target_index[0, 0].item() == 1 and a0.target_index[0, 2].item() == 0
    assert a0.newborn.tolist() == [[False, False, True]] and a0.instance[0, 2].item() == 7
    assert crit.layer_assignment(out, frame, a, 1) is a
    # with auxiliary layers both layers' boxes are exact under their own matching: zero box loss
    monkeypatch.setattr(criterion_module, "BOX_CODE_WEIGHTS", (1, 1, 0, 0, 0, 0, 0, 0, 0, 0))  # centres only
    exact = build_criterion(LossConfig(aux_layers=True), model)
    assert exact.frame_terms(out, frame, a)["box"].item() < 1e-5


def test_track_erasing_makes_the_next_frame_supervise_the_agent_as_a_newborn():
    """With ``erase`` = p each query holding an agent is dropped before the next frame with
    probability p (MOTR's track query erasing): that agent is then Hungarian-matched to a detection
    query as a newborn while the other tracks go on. p = 0 carries every held agent and draws no
    random number."""
    torch.manual_seed(0)
    crit, model = _criterion()
    clip = make_clip(0, 4)

    def run(erase):
        log = []

        def recording_assigner(out, frame, state):
            a = crit.assign(out, frame, state)
            log.append((state, a))
            return a

        with torch.no_grad():
            model.forward_clip(clip, recording_assigner, erase=erase)
        return log

    def held(state):  # instances the carried track queries hold
        return {int(i) for i in state.instance[0][state.valid[0] & state.assigned[0]]}

    def born(a):  # instances matched to a detection query this frame, and that query's index
        return {int(a.instance[0, q]): q for q in torch.nonzero(a.newborn[0]).flatten().tolist()}

    present = [{int(i) for i in f.gt_instance[0][f.gt_valid[0]]} for f in clip.frames]
    assert present == [{3, 7, 9}, {3, 7, 9}, {3, 7}, {3, 7}]  # pedestrian 9 leaves after frame 1
    rng = torch.get_rng_state()
    log = run(0.0)
    assert torch.equal(rng, torch.get_rng_state())
    assert held(log[0][0]) == set() and set(born(log[0][1])) == present[0]
    for t in range(1, 4):
        assert held(log[t][0]) == present[t - 1] and born(log[t][1]) == {}
    log = run(0.999999)
    for t in range(1, 4):
        assert held(log[t][0]) == set() and set(born(log[t][1])) == present[t]
    erased = carried = 0
    for seed in range(6):
        torch.manual_seed(seed)
        log = run(0.5)
        for t in range(1, 4):
            had = {int(i) for i in log[t - 1][1].instance[0][log[t - 1][1].matched[0]]}
            state, a = log[t]
            kept, new = held(state), born(a)
            assert kept <= had and set(new) == (had - kept) & present[t]  # an erased agent is a newborn again
            assert all(q >= state.num_slots for q in new.values())  # ... of a detection query
            erased, carried = erased + len(had - kept), carried + len(kept)
    assert erased > 0 and carried > 0


def test_quality_term_by_hand_on_the_matched_queries_only():
    """BCE of the quality logits of the matched queries towards exp(-centre distance / scale)."""
    from vip3d.criterion import quality_target
    crit, model = _criterion()
    frame, state = _two_agents_and_tracks(model, [3, 9])
    out = _output([100.0, 19.0, 0.0, 20.0, 40.0], num_tracks=2)
    a = crit.assign(out, frame, state)  # slot 0 holds agent 3 (x = 5 m), query 3 is agent 7's newborn (19 m)
    logits = torch.tensor([[math.log(3.0), 5.0, -5.0, 0.0, 7.0]], requires_grad=True)  # p = 0.75, .., 0.5, ..
    codes = out.codes[-1].clone().requires_grad_(True)
    loss = crit.loss_quality(logits, codes, frame, a)
    gt_xy = frame.gt_boxes[0, :, :2]
    xy = out.codes[-1][0, :, :2]
    t0 = math.exp(-float((xy[0] - gt_xy[1]).norm()))  # 95 m away: ~0
    t3 = math.exp(-float((xy[3] - gt_xy[0]).norm()))  # 1 m away: e^-1 at the scale of 1 m
    assert abs(t3 - math.exp(-1.0)) < 1e-6
    bce0 = -(t0 * math.log(0.75) + (1 - t0) * math.log(0.25))
    bce3 = math.log(2.0)  # p = 1/2: ln 2 whatever the target
    assert abs(loss.item() - (bce0 + bce3) / 2) < 1e-5
    loss.backward()
    assert logits.grad[0, [1, 2, 4]].abs().max() == 0  # unmatched queries are not rated
    assert codes.grad is None or codes.grad.abs().max() == 0  # the target is not a way to move boxes
    # the target itself: 1 on the agent, e^-1 one scale away, halved per ln 2 scales
    xy = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
    assert torch.allclose(quality_target(xy, torch.zeros(2, 2), 5.0), torch.tensor([1.0, math.exp(-1.0)]))
    assert abs(crit.weight("quality") - LossConfig().quality) < 1e-12


def test_quality_branch_trains_and_rescales_the_reported_score():
    """With HeadConfig.quality_branch the model outputs per-layer quality logits, the criterion adds
    the quality term, and detection_scores = sqrt(class score x quality)."""
    from dataclasses import replace
    cfg = replace(CPU_TINY.model, head=replace(CPU_TINY.model.head, quality_branch=True))
    torch.manual_seed(0)
    model = build_model(cfg)
    crit = build_criterion(LossConfig(), model)
    clip = make_clip(2)
    loss = crit(model, clip)
    assert "quality" in loss.terms and loss.terms["quality"] > 0
    with torch.no_grad():
        out = model.forward_frame(clip.frames[0], model.tracker.initial_state(1, torch.device("cpu")))
    assert out.quality.shape == out.logits.shape[:3]
    expected = (out.logits[-1].sigmoid().amax(-1) * out.quality[-1].sigmoid()).sqrt()
    assert torch.allclose(out.detection_scores, expected)
    assert not torch.allclose(out.detection_scores, out.scores)
    loss.total.backward()
    branch = model.head.quality_branches[-1][-1].weight
    assert branch.grad is not None and branch.grad.abs().sum() > 0
    # without the branch: no quality, no term, the class score is the reported score
    plain = build_model(CPU_TINY.model)
    assert "quality" not in build_criterion(LossConfig(), plain)(plain, clip).terms
    with torch.no_grad():
        out = plain.forward_frame(clip.frames[0], plain.tracker.initial_state(1, torch.device("cpu")))
    assert out.quality is None and torch.equal(out.detection_scores, out.scores)



def test_cue_term_by_hand_on_the_matched_queries_with_known_attributes():
    """Per attribute, class-weighted cross-entropy over the matched queries whose agent has it, summed."""
    import torch.nn.functional as F

    from vip3d.data.cues import NUM_CUE_LOGITS
    crit, model = _criterion()
    frame, state = _two_agents_and_tracks(model, [3, 9])
    out = _output([100.0, 19.0, 0.0, 20.0, 40.0], num_tracks=2)
    a = crit.assign(out, frame, state)  # slot 0 holds agent 3 (gt row 1), query 3 agent 7 (row 0)
    frame.gt_cues[0, 0] = torch.tensor([2, 1, 0])  # agent 7: right lit, braking
    frame.gt_cues[0, 1] = torch.tensor([0, 0, 0])
    frame.gt_cues_valid[0, :2] = torch.tensor([[True, True, False], [True, False, False]])  # agent 3: brake unknown
    crit.cue_class_weights = [torch.tensor([1.0, 4.0, 4.0, 4.0]), torch.tensor([1.0, 3.0]), torch.ones(3)]
    logits = torch.randn(1, 5, NUM_CUE_LOGITS, generator=torch.Generator().manual_seed(1), requires_grad=True)
    loss = crit.loss_cue(logits, frame, a)
    ind = logits[0, [0, 3], :4]  # slot 0 (agent 3, none), query 3 (agent 7, right)
    lp = F.log_softmax(ind, -1)
    indicator = -(1.0 * lp[0, 0] + 4.0 * lp[1, 2]) / (1.0 + 4.0)  # weighted mean, as torch's weight= does
    brake = -F.log_softmax(logits[0, 3, 4:6], -1)[1]  # only agent 7 has a known brake state
    assert abs(loss.item() - (indicator + brake).item()) < 1e-5
    loss.backward()
    assert logits.grad[0, [1, 2, 4]].abs().max() == 0  # unmatched queries are not supervised
    assert logits.grad[0, :, 6:].abs().max() == 0  # no pedestrian: no head term
    assert abs(crit.weight("cue") - LossConfig().cue) < 1e-12


def test_cue_head_trains_through_the_queries_and_the_perception_pass_has_no_trajectories():
    from dataclasses import replace
    cfg = replace(CPU_TINY.model, head=replace(CPU_TINY.model.head, cue_head=True, keypoints=True))
    torch.manual_seed(0)
    model = build_model(cfg)
    crit = build_criterion(LossConfig(), model)
    clip = make_clip(0, 1)
    loss = crit(model, clip, predict=False)
    assert set(loss.terms) == {"cls", "box", "image_heat", "image_depth", "image_offset", "cue"}
    loss.total.backward()
    assert model.head.cue_branch[-1].weight.grad.abs().sum() > 0
    assert model.head.layers[0].self_attn.in_proj_weight.grad.abs().sum() > 0  # the cue term reaches the decoder
    assert all(p.grad is None for p in model.decoder.parameters())  # nothing of the trajectory head ran
    assert "traj_reg" in crit(model, make_clip(0, 2)).terms
