"""StreamingInference: B = 1 frame by frame, stable ids, birth / miss / kill applied, reset per scene."""
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)  # shared 2-core machine: one thread is faster than two spinning

sys.path.insert(0, str(Path(__file__).resolve().parent / "model"))

from vip3d_synthetic import make_frame  # noqa: E402

from vip3d.config import CPU_TINY, BirthPass, ReportedVelocity, RuleScore, override  # noqa: E402
from vip3d.inference import StreamingInference  # noqa: E402
from vip3d.model import (
    build_model,  # noqa: E402
    track_rules,  # noqa: E402
)
from vip3d.model.boxes import decode_boxes  # noqa: E402
from vip3d.model.vip3d import with_newborns  # noqa: E402


def _stream(bias: float, birth_pass: str = "joint"):
    """An untrained cpu-tiny model whose every query scores sigmoid(bias); the newborn-suppression
    rule is off (every newborn of this model sits on its grid point, on top of the last frame's tracks)."""
    torch.manual_seed(0)
    cfg = CPU_TINY.model
    model = build_model(replace(cfg, track_rules=replace(cfg.track_rules, birth_suppress_m=0.0,
                                                         birth_pass=BirthPass(birth_pass))))
    for branch in model.head.cls_branches:
        torch.nn.init.zeros_(branch[-1].weight)  # scores = sigmoid(bias) for every query
        torch.nn.init.constant_(branch[-1].bias, bias)
    return model, StreamingInference(model, CPU_TINY)


def _set_bias(model, bias):
    for branch in model.head.cls_branches:
        torch.nn.init.constant_(branch[-1].bias, bias)


def test_ids_are_stable_and_misses_kill_after_five():
    model, stream = _stream(5.0)  # every query scores 0.993 >= birth
    qd = CPU_TINY.model.head.num_newborn
    p0 = stream.step(make_frame(0))
    assert p0.track_ids.tolist() == list(range(qd))  # all newborn, ids 0 .. 15
    assert p0.trajectories.shape == (qd, 3, 12, 2) and p0.boxes.shape == (qd, 9)
    assert torch.allclose(p0.traj_scores.sum(-1), torch.ones(qd))
    _set_bias(model, -5.0)  # from now on nothing scores above miss_score: tracks are missed
    for k in range(1, 6):
        p = stream.step(make_frame(k))
        assert len(p) == 0  # missed tracks are not reported
        alive = stream.state.track_id[stream.state.valid].tolist()
        assert alive == (list(range(qd)) if k < 5 else [])  # killed at the 5th consecutive miss
    _set_bias(model, 5.0)
    p = stream.step(make_frame(6))
    assert p.track_ids.tolist() == list(range(qd, 2 * qd))  # new ids, never reused


def test_tracks_are_reported_with_their_ids_next_frame():
    _, stream = _stream(5.0)
    qd = CPU_TINY.model.head.num_newborn
    stream.step(make_frame(0))
    p1 = stream.step(make_frame(1))
    # 16 tracks (ids 0..15, first) plus 16 newborns (16..31), every one reported
    assert p1.track_ids.tolist() == list(range(2 * qd))


def test_new_scene_resets_and_batch_must_be_one():
    _, stream = _stream(5.0)
    stream.step(make_frame(0))
    other = make_frame(1)
    other.scene_name = ["another"]
    p = stream.step(other)
    assert p.track_ids.tolist() == list(range(CPU_TINY.model.head.num_newborn))
    from vip3d.data.batch import FrameBatch
    with pytest.raises(ValueError, match="B = 1"):
        stream.step(FrameBatch.cat([make_frame(0), make_frame(0)]))


def test_separate_birth_pass_takes_newborns_from_the_frame_decoded_without_tracks():
    model, stream = _stream(5.0, birth_pass="separate")  # every query is born or kept
    qd = CPU_TINY.model.head.num_newborn
    p0 = stream.step(make_frame(0))  # no tracks yet: one pass, as with "joint"
    state = stream.state
    frame = make_frame(1)
    with torch.no_grad():
        enc = model.encode(frame)
        joint = model.decode(frame, state, enc)
        alone = model.decode(frame, model.tracker.initial_state(1, torch.device("cpu")), enc)
    p1 = stream.step(frame)
    assert p1.track_ids.tolist() == list(range(2 * qd))
    # tracks: the joint pass's track queries; newborns: the detection queries decoded alone
    assert torch.allclose(p1.boxes[:qd], decode_boxes(joint.codes[-1][0, :qd]))
    assert torch.allclose(p1.boxes[qd:], decode_boxes(alone.codes[-1][0]))
    qa = alone.query.shape[1]
    assert torch.allclose(p1.trajectories[qd:], model.trajectories(alone, torch.zeros(qa, dtype=torch.long),
                                                                   torch.arange(qa))[0])
    assert torch.allclose(p1.query_features[:qd], joint.query[0, :qd])
    assert torch.allclose(p1.query_features[qd:], alone.query[0])
    # which differ from the joint pass's newborns (those attended to the tracks; this untrained
    # model's boxes sit on the reference points either way, its query features do not)
    assert not torch.allclose(p1.query_features[qd:], joint.query[0, qd:], atol=1e-3)
    assert len(p0) == qd
    with pytest.raises(ValueError, match="without track queries"):
        with_newborns(joint, joint)


def test_birth_pass_is_checked():
    with pytest.raises(ValueError, match="'both' is not one of \\['joint', 'separate'\\]"):
        override(CPU_TINY, {"model": {"track_rules": {"birth_pass": "both"}}})


def test_rules_read_the_detection_score_when_asked():
    """Every query's class score is 0.993 and its predicted quality 0.007: on the class score every
    newborn is born, on sqrt(class x quality) = 0.08 none is."""
    born = {}
    for rule in ("class", "detection"):
        torch.manual_seed(0)
        cfg = CPU_TINY.model
        cfg = replace(cfg, head=replace(cfg.head, quality_branch=True),
                      track_rules=replace(cfg.track_rules, birth_suppress_m=0.0, rule_score=RuleScore(rule)))
        model = build_model(cfg)
        _set_bias(model, 5.0)
        for branch in model.head.cls_branches:
            torch.nn.init.zeros_(branch[-1].weight)
        for branch in model.head.quality_branches:
            torch.nn.init.zeros_(branch[-1].weight)
            torch.nn.init.constant_(branch[-1].bias, -5.0)
        pred = StreamingInference(model, replace(CPU_TINY, model=cfg)).step(make_frame(0))
        born[rule] = len(pred)
        assert torch.allclose(pred.scores, torch.full((len(pred),), (0.9933 * 0.0067) ** 0.5), atol=1e-3)
    assert born == {"class": CPU_TINY.model.head.num_newborn, "detection": 0}


def _motion_stream(**rules):
    torch.manual_seed(0)
    cfg = CPU_TINY.model
    cfg = replace(cfg, track_rules=replace(cfg.track_rules, birth_suppress_m=0.0, **rules))
    model = build_model(cfg)
    _set_bias(model, 5.0)  # every query is born and kept
    for branch in model.head.cls_branches:
        torch.nn.init.zeros_(branch[-1].weight)
    return model, StreamingInference(model, replace(CPU_TINY, model=cfg))


def test_motion_sets_a_tracks_reported_velocity(monkeypatch):
    """reported_velocity MOTION: a track's reported box velocity follows its displacement since its
    last frame (make_frame's ego drives 1 m along +x per frame, without turning), a newborn's stays
    the regressed one."""
    monkeypatch.setattr(track_rules, "MOVING_MIN_SPEED_MPS", 0.0)  # every track has moved
    model, stream = _motion_stream(reported_velocity=ReportedVelocity.MOTION)
    qd = CPU_TINY.model.head.num_newborn
    p0 = stream.step(make_frame(0))
    state, frame = stream.state, make_frame(1)
    with torch.no_grad():
        out = model.decode(frame, state, model.encode(frame))
    p1 = stream.step(frame)
    assert p1.track_ids[:qd].tolist() == p0.track_ids.tolist()  # tracks first, same order
    moved = p1.boxes[:qd, :2] + torch.tensor([1.0, 0.0]) - p0.boxes[:, :2]  # in the ego frame of frame 1
    assert torch.allclose(p1.boxes[:qd, 7:9], moved / 0.5, atol=1e-4)
    regressed = decode_boxes(out.codes[-1][0])
    assert torch.equal(p1.boxes[qd:, 7:9], regressed[qd:, 7:9])  # newborns: the regressed velocity
    assert torch.allclose(out.agent_yaw[0], regressed[:, 6])  # the prediction frame is the box's


def test_reported_velocity_is_the_regressed_one_by_default():
    _, stream = _motion_stream()
    stream.step(make_frame(0))
    state, frame = stream.state, make_frame(1)
    with torch.no_grad():
        out = stream.model.decode(frame, state, stream.model.encode(frame))
    p1 = stream.step(frame)
    assert torch.equal(p1.boxes[:, 7:9], decode_boxes(out.codes[-1][0])[:, 7:9])


def test_motion_input_starts_silent_then_reaches_only_tracks_with_a_past():
    """PredictionConfig.motion_input_frames: a zero-initialised MLP of each track's past centres joins
    its agent feature; the same weights otherwise give the same trajectories, and once it is non-zero it
    changes the trajectories of tracks that have a past and of no newborn."""
    _, plain = _motion_stream()
    cfg = replace(plain.model.cfg, prediction=replace(plain.model.cfg.prediction, motion_input_frames=2))
    model = build_model(cfg)
    missing = model.load_state_dict(plain.model.state_dict(), strict=False).missing_keys
    assert sorted(missing) == [f"motion_embed.{i}.{p}" for i in (0, 2) for p in ("bias", "weight")]
    stream = StreamingInference(model, replace(CPU_TINY, model=cfg))
    qd = CPU_TINY.model.head.num_newborn

    def second_frame_trajectories(s):
        s.reset()
        s.step(make_frame(0))
        frame = make_frame(1)
        with torch.no_grad():
            out = s.model.decode(frame, s.state, s.model.encode(frame))
            q = out.query.shape[1]
            return s.model.trajectories(out, torch.zeros(q, dtype=torch.long), torch.arange(q))[0]

    silent, reference = second_frame_trajectories(stream), second_frame_trajectories(plain)
    assert torch.allclose(silent, reference, atol=1e-6)
    # a non-zero output layer (zero biases: an all-zero input, a newborn's, then adds exactly nothing)
    torch.manual_seed(1)
    torch.nn.init.normal_(model.motion_embed[2].weight, std=0.5)
    torch.nn.init.zeros_(model.motion_embed[0].bias)
    moved = second_frame_trajectories(stream)
    change = (moved - silent).abs().flatten(1).amax(dim=1)  # per query
    assert change[:qd].min() > 1e-4  # every track (all have a past: every query of frame 0 was kept)
    assert change[qd:].max() < 1e-6  # no newborn


def test_motion_input_leaves_every_other_weight_and_the_random_stream_alone():
    # so a run with the option on pairs with one without: same initial weights, data flips and erasures
    cfg = CPU_TINY.model
    with_motion = replace(cfg, prediction=replace(cfg.prediction, motion_input_frames=2))
    torch.manual_seed(0)
    a, after_a = build_model(cfg), torch.rand(3)
    torch.manual_seed(0)
    b, after_b = build_model(with_motion), torch.rand(3)
    assert torch.equal(after_a, after_b)
    sa, sb = a.state_dict(), b.state_dict()
    assert set(sb) - set(sa) == {f"motion_embed.{i}.{p}" for i in (0, 2) for p in ("weight", "bias")}
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
