"""Tracker: velocity + ego-motion propagation, carrying queries; the track rules (model/track_rules.py)."""
from dataclasses import replace

import torch

from vip3d.config import BirthPass, ReportedVelocity, TrackerConfig, TrackRulesConfig
from vip3d.model import track_rules
from vip3d.model.tracker import QueryTracker

RULES = TrackRulesConfig(birth_score=0.4, miss_score=0.35, max_misses=5)


def _tracker():
    return QueryTracker(TrackerConfig(max_tracks=8), 8, 2)


def _keep(cfg, *args, **kw):
    return track_rules.keep(cfg, *args, **kw)


def test_propagation_by_velocity_and_ego_motion():
    tr = _tracker()
    s = tr.initial_state(1, torch.device("cpu"))
    s.ref_ego = torch.tensor([[[10.0, 0.0, 0.8]]])
    s.velocity = torch.tensor([[[2.0, 0.0]]])
    s.valid = torch.ones(1, 1, dtype=torch.bool)
    s.started[:] = True
    s.timestamp_s[:] = 100.0
    s.T_global_ego = torch.eye(4, dtype=torch.float64)[None].clone()
    s.T_global_ego[0, :2, 3] = torch.tensor([5000.0, 3000.0])
    # new ego: 1 m further along global x and turned 90 deg left; half a second later
    T_new = torch.eye(4, dtype=torch.float64)[None].clone()
    T_new[0, :2, 3] = torch.tensor([5001.0, 3000.0])
    T_new[0, :2, :2] = torch.tensor([[0.0, -1.0], [1.0, 0.0]])
    out = tr.propagate(s, T_new, torch.tensor([100.5], dtype=torch.float64))
    # the agent moved to global x offset 11 m (old ego) -> 10 m ahead of the new ego position along
    # global +x, which is the new ego's -y: (0, -10)
    assert torch.allclose(out[0, 0], torch.tensor([0.0, -10.0, 0.8]), atol=1e-4)


def test_birth_miss_kill():
    tr = _tracker()
    s = tr.initial_state(1, torch.device("cpu"))
    q = 3  # newborn detection queries, no tracks yet
    scores = torch.tensor([[0.5, 0.39, 0.9]])
    keep, ids, misses, reported, next_id = _keep(RULES, s, scores, torch.ones(1, q, dtype=torch.bool))
    assert keep.tolist() == [[True, False, True]] and ids[0, [0, 2]].tolist() == [0, 1] and next_id.item() == 2
    s = tr.carry(s, torch.randn(1, q, 8), torch.zeros(1, q, 3), torch.zeros(1, q, 2), keep, ids, misses,
                 torch.zeros_like(ids), torch.zeros_like(keep), torch.eye(4)[None], torch.zeros(1), next_id)
    assert s.valid.tolist() == [[True, True]] and s.track_id.tolist() == [[0, 1]]
    assert s.memory_valid[0, :, -1].all() and not s.memory_valid[0, :, :-1].any()
    # next frames: track 0 scores 0.3 (missed), track 1 scores 0.36 (hit), one newborn at 0.1
    score_of = {0: 0.3, 1: 0.36}
    for frame in range(5):
        qt = s.num_slots
        scores = torch.tensor([[score_of[int(i)] for i in s.track_id[0]] + [0.1]])
        keep, ids, misses, reported, next_id = _keep(RULES, s, scores, torch.ones(1, qt + 1, dtype=torch.bool))
        assert ids[0, reported[0]].tolist() == [1]  # a missed track is not reported
        s = tr.carry(s, torch.randn(1, qt + 1, 8), torch.zeros(1, qt + 1, 3), torch.zeros(1, qt + 1, 2), keep, ids,
                     misses, torch.zeros_like(ids), torch.zeros_like(keep), torch.eye(4)[None], torch.zeros(1), next_id)
        alive = s.track_id[0, s.valid[0]].tolist()
        assert alive == ([0, 1] if frame < 4 else [1])  # killed at its 5th consecutive miss
        if frame < 4:
            assert s.misses[0, 0].item() == frame + 1 and s.misses[0, 1].item() == 0


def test_births_are_suppressed_near_live_tracks_and_better_newborns():
    tr = _tracker()
    s = tr.initial_state(1, torch.device("cpu"))
    s.query = torch.zeros(1, 1, 8)  # one live track at the origin (class 0)
    s.valid = torch.ones(1, 1, dtype=torch.bool)
    s.misses = torch.zeros(1, 1, dtype=torch.long)
    s.track_id = torch.zeros(1, 1, dtype=torch.long)
    s.next_id = torch.ones(1, dtype=torch.long)
    # query 0: the track (hit). Newborns: 1 on the track (suppressed), 2 and 3 within 1 m of each other
    # (3 scores higher and wins), 4 a pedestrian next to the track (other class: born), 5 far (born)
    scores = torch.tensor([[0.9, 0.95, 0.6, 0.7, 0.8, 0.5]])
    centres = torch.tensor([[[0.0, 0.0], [0.5, 0.0], [10.0, 0.0], [10.8, 0.0], [0.3, 0.3], [30.0, 0.0]]])
    labels = torch.tensor([[0, 0, 0, 0, 1, 0]])
    valid = torch.ones(1, 6, dtype=torch.bool)
    keep, ids, _, reported, next_id = _keep(RULES, s, scores, valid, centres=centres, labels=labels)
    assert keep.tolist() == [[True, False, False, True, True, True]]
    assert reported.tolist() == keep.tolist() and next_id.item() == 4
    # without positions (or with the rule off) every newborn above the birth score is born
    keep, *_ = _keep(RULES, s, scores, valid)
    assert keep.all()


def _four_tracks(tr):
    s = tr.initial_state(1, torch.device("cpu"))
    s.query = torch.zeros(1, 4, 8)
    s.valid = torch.ones(1, 4, dtype=torch.bool)
    s.misses = torch.zeros(1, 4, dtype=torch.long)
    s.track_id = torch.tensor([[3, 5, 8, 9]])  # slots in birth order, oldest first
    s.next_id = torch.tensor([10])
    return s


def test_duplicate_tracks_merge_into_the_oldest():
    tr, rules = _tracker(), replace(RULES, merge_radius_m=2.0)
    s = _four_tracks(tr)
    # tracks 3 and 5 on one vehicle (1 m apart), 8 a pedestrian on top of them (other class), 9 is
    # 1.5 m from 5 but 2.5 m from 3: 5 is merged into 3, so 9 has no surviving track within 2 m
    scores = torch.tensor([[0.9, 0.95, 0.9, 0.9]])
    centres = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.5, 0.0], [2.5, 0.0]]])
    labels = torch.tensor([[0, 0, 1, 0]])
    keep, ids, _, reported, _ = _keep(rules, s, scores, torch.ones(1, 4, dtype=torch.bool),
                                                  centres=centres, labels=labels)
    assert keep.tolist() == [[True, False, True, True]] and reported.tolist() == keep.tolist()
    # a missed older track merges nothing: 5 stays (missed tracks are not reported, not merged into)
    scores = torch.tensor([[0.1, 0.95, 0.9, 0.9]])
    keep, _, misses, reported, _ = _keep(rules, s, scores, torch.ones(1, 4, dtype=torch.bool),
                                                     centres=centres, labels=labels)
    assert keep.tolist() == [[True, True, True, False]]  # 9 within 2 m of 5 now
    assert reported.tolist() == [[False, True, True, False]] and misses[0, 0].item() == 1
    # off by default
    keep, *_ = _keep(RULES, s, torch.full((1, 4), 0.9), torch.ones(1, 4, dtype=torch.bool),
                                         centres=centres, labels=labels)
    assert keep.all()


def test_separate_births_are_suppressed_near_missed_tracks_too():
    base = replace(RULES, birth_suppress_m=1.5)
    s = _four_tracks(_tracker())
    # track 3 is missed (0.1); a newborn (slot 4) sits on it
    scores = torch.tensor([[0.1, 0.9, 0.9, 0.9, 0.8]])
    centres = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [0.5, 0.0]]])
    labels = torch.zeros(1, 5, dtype=torch.long)
    valid = torch.ones(1, 5, dtype=torch.bool)
    joint, *_ = _keep(base, s, scores, valid, centres=centres, labels=labels)
    separate, *_ = _keep(replace(base, birth_pass=BirthPass.SEPARATE), s, scores, valid, centres=centres, labels=labels)
    assert joint[0, 4] and not separate[0, 4]
    assert joint[0, :4].all() and separate[0, :4].all()  # the missed track lives on in both


def test_track_velocity_from_its_displacement_then_blended():
    tr = QueryTracker(TrackerConfig(displacement_weight=0.5), 8, 2)
    s = tr.initial_state(1, torch.device("cpu"))
    # two track slots and their last boxes (old ego frame); slot 1 is older than slot 0
    s.ref_ego = torch.tensor([[[10.0, 0.0, 0.8], [0.0, 5.0, 0.8]]])
    s.velocity = torch.tensor([[[0.1, 0.0], [0.0, 4.0]]])  # slot 0: regressed at birth; slot 1: from motion
    s.valid = torch.ones(1, 2, dtype=torch.bool)
    s.query, s.memory = torch.zeros(1, 2, 8), torch.zeros(1, 2, 4, 8)
    s.memory_valid = torch.tensor([[[False, False, False, True], [False, False, True, True]]])  # ages 1 and 2+
    s.started[:] = True
    s.timestamp_s[:] = 100.0
    s.T_global_ego = torch.eye(4, dtype=torch.float64)[None].clone()
    # new ego: 1 m further along x, turned 90 deg left; half a second later
    T_new = torch.eye(4, dtype=torch.float64)[None].clone()
    T_new[0, 0, 3] = 1.0
    T_new[0, :2, :2] = torch.tensor([[0.0, -1.0], [1.0, 0.0]])
    # this frame's boxes (new ego frame): slot 0 moved +2 m along old x (-> new -y), slot 1 +1 m along old y;
    # a third query is a newborn with its regressed velocity
    # old (10, 0) -> new (0, -9); moved 2 m along old +x = new -y: (0, -11)
    # old (0, 5) -> new (5, 1); moved 1 m along old +y = new +x: (6, 1)
    centre = torch.tensor([[[0.0, -11.0, 0.8], [6.0, 1.0, 0.8], [3.0, 3.0, 0.8]]])
    regressed = torch.tensor([[[0.2, 0.2], [0.3, 0.3], [1.5, -1.5]]])
    v = tr.track_velocity(s, centre, regressed, T_new, torch.tensor([100.5], dtype=torch.float64))
    # slot 0, first displacement: 2 m / 0.5 s along new -y, as is
    assert torch.allclose(v[0, 0], torch.tensor([0.0, -4.0]), atol=1e-5)
    # slot 1: displacement 1 m / 0.5 s along new +x = (2, 0), its old (0, 4) is new (4, 0): mean (3, 0)
    assert torch.allclose(v[0, 1], torch.tensor([3.0, 0.0]), atol=1e-5)
    assert torch.equal(v[0, 2], regressed[0, 2])  # the newborn keeps its regressed velocity
    # weight 0: the regressed velocities, untouched (MUTR3D)
    tr.cfg = replace(tr.cfg, displacement_weight=0.0)
    assert torch.equal(tr.track_velocity(s, centre, regressed, T_new, torch.tensor([100.5], dtype=torch.float64)), regressed)


def test_snap_moves_tracks_to_the_nearest_proposal_of_their_class_within_the_radius():
    tr, rules = _tracker(), TrackRulesConfig(snap_radius_m=3.0)
    s = tr.initial_state(1, torch.device("cpu"))
    s = replace(s, valid=torch.tensor([[True, True, True, False]]), label=torch.tensor([[0, 1, 0, 0]]))
    ref = torch.tensor([[[10.0, 0.0, 1.0], [0.0, 5.0, 1.0], [-20.0, 0.0, 1.0], [30.0, 0.0, 1.0]]])
    points = torch.tensor([[[12.0, 1.0, 0.7],    # vehicle, 2.2 m from track 0: taken
                            [11.0, -0.5, 0.9],   # vehicle, 1.1 m from track 0 but a weak peak
                            [0.5, 5.0, 0.9],     # pedestrian 0.5 m from track 1: taken
                            [-20.5, 0.0, 0.8],   # a pedestrian 0.5 m from track 2, a vehicle: not taken
                            [30.0, 0.5, 0.8]]])  # near the padded slot 3: ignored
    labels = torch.tensor([[0, 0, 1, 1, 0]])
    peaks = torch.tensor([[0.5, 0.05, 0.3, 0.9, 0.9]])  # below SNAP_MIN_PEAK (0.1): the weak one
    out, snapped = track_rules.snap(rules, ref, s, points, labels, peaks)
    assert snapped.tolist() == [[True, True, False, False]]
    assert torch.equal(out[0, 0], points[0, 0]) and torch.equal(out[0, 1], points[0, 2])
    assert torch.equal(out[0, 2], ref[0, 2]) and torch.equal(out[0, 3], ref[0, 3])
    # out of the radius: stays; radius 0 (the default): nothing moves
    far, snapped = track_rules.snap(rules, ref + torch.tensor([0.0, 10.0, 0.0]), s, points, labels, peaks)
    assert not snapped.any()
    assert torch.equal(far, ref + torch.tensor([0.0, 10.0, 0.0]))
    assert torch.equal(track_rules.snap(TrackRulesConfig(), ref, s, points, labels, peaks)[0], ref)


def test_carry_keeps_each_tracks_class():
    tr = _tracker()
    s = tr.initial_state(1, torch.device("cpu"))
    keep = torch.tensor([[False, True, True]])
    ids = torch.zeros(1, 3, dtype=torch.long)
    s = tr.carry(s, torch.randn(1, 3, 8), torch.zeros(1, 3, 3), torch.zeros(1, 3, 2), keep, ids, ids.clone(),
                 ids.clone(), torch.zeros_like(keep), torch.eye(4)[None], torch.zeros(1),
                 torch.zeros(1, dtype=torch.long), labels=torch.tensor([[1, 1, 0]]))
    assert s.label.tolist() == [[1, 0]]


def test_snapping_puts_a_tracks_decoder_reference_on_a_proposal_of_its_class(monkeypatch):
    """With track_rules.snap_radius_m the reference point the decoder gets for a track is the nearest
    heatmap proposal of the track's class (the class the track was carried with)."""
    from vip3d_synthetic import make_clip

    from vip3d.config import CPU_TINY
    from vip3d.model import build_model
    from vip3d.model.image_aux import camera_rays
    cfg = CPU_TINY.model
    cfg = replace(cfg, track_rules=replace(cfg.track_rules, snap_radius_m=1000.0))
    monkeypatch.setattr(track_rules, "SNAP_MIN_PEAK", 0.0)  # an untrained image head peaks below 0.1
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    clip = make_clip(0, length=2)
    seen = []
    head_forward = model.head.forward
    model.head.forward = lambda query, ref, *a: seen.append(ref.clone()) or head_forward(query, ref, *a)
    with torch.no_grad():
        out = model.forward_frame(clip.frames[0], model.tracker.initial_state(1, torch.device("cpu")))
        labels = out.logits[-1].argmax(-1)
        keep = torch.zeros_like(out.valid)
        keep[0, :3] = True
        zeros, first = torch.zeros_like(labels), clip.frames[0]
        state = model.tracker.carry(model.tracker.initial_state(1, torch.device("cpu")), out.query,
                                    out.codes[-1][..., :3], out.codes[-1][..., 8:10], keep,
                                    torch.arange(keep.shape[1])[None], zeros, zeros, keep, first.T_global_ego,
                                    first.timestamp_s, torch.tensor([3]), labels=labels)
        frame = clip.frames[1]
        propagated = model.tracker.propagate(state, frame.T_global_ego, frame.timestamp_s)
        model.forward_frame(frame, state)
        features = model.image_features(frame.images)
        image = model.image_aux(features[0], camera_rays(frame.ego_to_image, tuple(frame.images.shape[-2:]),
                                                         tuple(features[0].shape[-2:])))
        points, _, peaks, prop_labels = model.proposals(features[0], image, frame.ego_to_image,
                                                    tuple(frame.images.shape[-2:]))
    track_ref = seen[-1][0, :state.num_slots]
    for slot in range(state.num_slots):
        same = (prop_labels[0] == state.label[0, slot]) & (peaks[0] >= track_rules.SNAP_MIN_PEAK)
        if not same.any():
            assert torch.allclose(track_ref[slot], propagated[0, slot])
            continue
        d = (points[0, same, :2] - propagated[0, slot, :2]).norm(dim=-1)
        assert torch.allclose(track_ref[slot], points[0, same][d.argmin()], atol=1e-5)
    assert state.num_slots == 3 and not torch.allclose(track_ref, propagated[0])


def test_a_track_that_did_not_snap_is_missed_with_miss_unsnapped():
    """miss_unsnapped: a track scoring above miss_score but without a proposal to snap to counts a miss
    (not reported, killed after max_misses); without the option, or without snap results, the score rules."""
    for on in (True, False):
        tr, RULES_ON = _tracker(), TrackRulesConfig(max_misses=2, snap_radius_m=5.0, miss_unsnapped=on)
        s = tr.initial_state(1, torch.device("cpu"))
        s = replace(s, query=torch.zeros(1, 2, 8), valid=torch.ones(1, 2, dtype=torch.bool), track_id=torch.tensor([[4, 5]]),
                    misses=torch.zeros(1, 2, dtype=torch.long), next_id=torch.tensor([6]))
        scores = torch.tensor([[0.9, 0.9, 0.1]])  # two tracks well above miss_score, one weak newborn
        snapped = torch.tensor([[True, False]])
        keep, ids, misses, reported, _ = _keep(RULES_ON, s, scores, torch.ones(1, 3, dtype=torch.bool),
                                                           snapped=snapped)
        assert reported.tolist() == ([[True, False, False]] if on else [[True, True, False]])
        assert misses[0, :2].tolist() == ([0, 1] if on else [0, 0]) and keep[0, :2].all()
        # a second frame without a proposal kills it (max_misses 2)
        s2 = replace(s, misses=misses[:, :2])
        keep2, *_ = _keep(RULES_ON, s2, scores, torch.ones(1, 3, dtype=torch.bool), snapped=snapped)
        assert keep2[0, :2].tolist() == ([True, False] if on else [True, True])
        # no snap results (a model without proposals): only the scores decide
        _, _, _, reported, _ = _keep(RULES_ON, s, scores, torch.ones(1, 3, dtype=torch.bool))
        assert reported[0, :2].all()


def test_a_newborn_near_a_missed_track_takes_over_its_id():
    cfg = replace(RULES, birth_suppress_m=1.5, birth_pass=BirthPass.SEPARATE, reid_radius_m=4.0)
    tr = _tracker()
    s = _four_tracks(tr)  # ids 3, 5, 8, 9 at slots 0-3
    # tracks 3, 5 and 8 (a pedestrian) missed (0.1), 9 hit. Newborns (slots 4-7): 4 (0.8) 2 m from 3
    # -> takes 3; 5 (0.7) 2.5 m from 3 (taken) and 6.0 m from 5 -> new id; 6 (0.9) a vehicle 3 m
    # from pedestrian 8 -> new id; 7 6 m from hit track 9 -> new id (ids in query order)
    scores = torch.tensor([[0.1, 0.1, 0.1, 0.9, 0.8, 0.7, 0.9, 0.6]])
    centres = torch.tensor([[[0.0, 0.0], [5.5, 0.0], [20.0, 0.0], [40.0, 0.0],
                             [2.0, 0.0], [0.0, 2.5], [23.0, 0.0], [46.0, 0.0]]])
    labels = torch.tensor([[0, 0, 1, 0, 0, 0, 0, 0]])
    valid = torch.ones(1, 8, dtype=torch.bool)
    keep, ids, misses, reported, next_id = _keep(cfg, s, scores, valid, centres=centres, labels=labels)
    assert ids[0, 4].item() == 3 and ids[0, 5:].tolist() == [10, 11, 12] and next_id.item() == 13
    # track 3 handed its id on and is killed; 5 and 8 (missed, not taken) live on; 9 is hit
    assert keep.tolist() == [[False, True, True, True, True, True, True, True]]
    assert reported.tolist() == [[False, False, False, True, True, True, True, True]]
    assert misses[0, :4].tolist() == [1, 1, 1, 0]
    # newborn 5 moved to 3.5 m from 3 and 2.0 m from 5: 4 still takes 3 (better score, 2 m), 5 takes 5
    centres[0, 5] = torch.tensor([3.5, 0.0])
    keep, ids, _, _, next_id = _keep(cfg, s, scores, valid, centres=centres, labels=labels)
    assert ids[0, 4:].tolist() == [3, 5, 10, 11] and next_id.item() == 12
    assert keep[0, :4].tolist() == [False, False, True, True]
    # off (0): every newborn gets a new id and the missed tracks live on
    keep, ids, *_ = _keep(replace(cfg, reid_radius_m=0.0), s, scores, valid, centres=centres, labels=labels)
    assert keep.all() and ids[0, 4:].tolist() == [10, 11, 12, 13]


def _pose(x: float, y: float, yaw: float) -> torch.Tensor:
    """(1, 4, 4) float64 ego -> global at (x, y), turned ``yaw``."""
    import math
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, :2, :2] = torch.tensor([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    T[0, :2, 3] = torch.tensor([x, y])
    return T


def _in_ego(T: torch.Tensor, xy_global: list[list[float]]) -> torch.Tensor:
    """(1, N, 3) centres at ``xy_global`` (z 0.8) in the ego frame of ``T``."""
    g = torch.tensor([[x, y, 0.8, 1.0] for x, y in xy_global], dtype=torch.float64)
    return torch.einsum("ij,nj->ni", torch.linalg.inv(T[0]), g)[None, :, :3].float()


def _carry_all(tr, s, centre, T, t):
    q = centre.shape[1]
    keep = torch.ones(1, q, dtype=torch.bool)
    ids = torch.arange(q)[None]
    zeros = torch.zeros_like(ids)
    return tr.carry(s, torch.zeros(1, q, 8), centre, torch.zeros(1, q, 2), keep, ids, zeros, zeros,
                    torch.zeros_like(keep), T, torch.tensor([t], dtype=torch.float64), torch.tensor([q]))


def test_motion_runs_from_the_oldest_kept_centre_across_ego_motion():
    """A track's motion (the reported velocity with track_rules.reported_velocity MOTION) is the
    displacement from the oldest of its last MOTION_FRAMES (4) centres (kept in the global frame) to
    its current one, seen in the current ego frame."""
    import math
    tr = _tracker()
    s = tr.initial_state(1, torch.device("cpu"))
    # global: A drives +4 m per frame along x from (10, 0); B stands at (0, 5) (drifting 0.1 m per frame)
    poses = [_pose(5000.0, 3000.0, 0.0), _pose(5001.0, 3000.0, math.pi / 2), _pose(5002.0, 3001.0, math.pi)]
    a = lambda k: [5010.0 + 4 * k, 3000.0]
    b = lambda k: [5000.0, 3005.0 + 0.1 * k]
    s = _carry_all(tr, s, _in_ego(poses[0], [a(0), b(0)]), poses[0], 100.0)
    # frame 1: A, B and a newborn C at (5003, 3003)
    s = _carry_all(tr, s, _in_ego(poses[1], [a(1), b(1), [5003.0, 3003.0]]), poses[1], 100.5)
    assert s.num_slots == 3 and s.past_xyz.shape == (1, 3, 4, 3)
    assert torch.isnan(s.past_time_s[0, 2, -2]) and float(s.past_time_s[0, 2, -1]) == 100.5  # C: one centre
    assert torch.allclose(s.past_xyz[0, 0, -2:, :2], torch.tensor([a(0), a(1)], dtype=torch.float64), atol=1e-6)
    # frame 2 (ego at (5002, 3001) facing global -x): A at a(2), B at b(2), C moved to (5003, 3005), newborn D
    centre = _in_ego(poses[2], [a(2), b(2), [5003.0, 3005.0], [4990.0, 3000.0]])
    t2 = torch.tensor([101.0], dtype=torch.float64)
    disp, elapsed, has_past = tr.motion(s, centre, poses[2], t2)
    # A: 8 m along global +x = the ego's -x, in 1 s; C: 2 m along global +y = the ego's -y, in 0.5 s
    assert torch.allclose(disp[0, 0], torch.tensor([-8.0, 0.0], dtype=torch.float64), atol=1e-5)
    assert torch.allclose(disp[0, 2], torch.tensor([0.0, -2.0], dtype=torch.float64), atol=1e-5)
    assert elapsed[0].tolist() == [1.0, 1.0, 0.5] and has_past.all()
    motion = TrackRulesConfig(reported_velocity=ReportedVelocity.MOTION)
    v = track_rules.reported_velocity(motion, s, centre, torch.full((1, 4, 2), 9.0), poses[2], t2)
    assert torch.allclose(v[0, [0, 2]], torch.tensor([[-8.0, 0.0], [0.0, -4.0]]), atol=1e-4)
    # B did not move faster than MOVING_MIN_SPEED_MPS (0.5 m/s): the given (regressed) velocity, as the newborn D
    assert v[0, 1].tolist() == v[0, 3].tolist() == [9.0, 9.0]
    regressed = track_rules.reported_velocity(TrackRulesConfig(), s, centre, torch.full((1, 4, 2), 9.0), poses[2], t2)
    assert (regressed == 9.0).all()  # REGRESSED (the default): the decoder's everywhere
    # prediction.frame_heading MOTION's frame: A's x axis along the ego's -x (pi), C's along -y (-pi/2);
    # B (slower than 0.5 m/s) and the newborn D keep their box yaw
    box_yaw = torch.tensor([[0.3, 0.4, 0.5, 0.6]])
    yaw = track_rules.motion_yaw(s, centre, box_yaw, poses[2], t2)
    assert abs(abs(float(yaw[0, 0])) - math.pi) < 1e-5 and abs(float(yaw[0, 2]) + math.pi / 2) < 1e-5
    assert yaw[0, [1, 3]].tolist() == box_yaw[0, [1, 3]].tolist()
    # one frame more: 4 centres kept, frame 0's is still A's oldest: 12 m in 1.5 s
    s = _carry_all(tr, s, centre, poses[2], 101.0)
    poses.append(_pose(5002.0, 3001.0, math.pi))
    centre = _in_ego(poses[3], [a(3), b(3), [5003.0, 3007.0], [4990.0, 3000.0]])
    disp, elapsed, _ = tr.motion(s, centre, poses[3], torch.tensor([101.5], dtype=torch.float64))
    assert torch.allclose(disp[0, 0], torch.tensor([-12.0, 0.0], dtype=torch.float64), atol=1e-5)
    assert elapsed[0, 0] == 1.5 and elapsed[0, 3] == 0.5


def test_a_padded_slot_has_no_motion():
    tr = QueryTracker(TrackerConfig(), 8, 2)
    s = _carry_all(tr, tr.initial_state(1, torch.device("cpu")), torch.ones(1, 2, 3), torch.eye(4)[None].double(), 0.0)
    s.valid = torch.tensor([[True, False]])
    disp, elapsed, has_past = tr.motion(s, 3 * torch.ones(1, 2, 3), torch.eye(4)[None].double(),
                                        torch.tensor([0.5], dtype=torch.float64))
    assert has_past.tolist() == [[True, False]] and disp[0, 1].tolist() == [0.0, 0.0] and elapsed[0, 1] == 0.0
    assert torch.allclose(disp[0, 0], torch.tensor([2.0, 2.0], dtype=torch.float64))


def test_past_offsets_are_seen_from_the_agent_now():
    """PredictionConfig.motion_input_frames' input: the track's last centres minus its current one, in the
    agent's frame (x along its yaw), oldest first, unknown ones 0; newborn (detection) slots have none."""
    import math
    tr = _tracker()
    s = tr.initial_state(1, torch.device("cpu"))
    poses = [_pose(100.0, 50.0, 0.0), _pose(101.0, 50.0, math.pi / 2), _pose(103.0, 51.0, math.pi)]
    a = lambda k: [110.0 + 4 * k, 50.0]  # A drives +4 m per frame along global x
    s = _carry_all(tr, s, _in_ego(poses[0], [a(0)]), poses[0], 10.0)
    s = _carry_all(tr, s, _in_ego(poses[1], [a(1), [90.0, 40.0]]), poses[1], 10.5)  # B born at frame 1
    centre = _in_ego(poses[2], [a(2), [90.0, 41.0], [80.0, 80.0]])  # + a detection slot
    # A heads along global +x = the ego's -x (ego faces global -x): yaw pi in the ego frame
    yaw = torch.tensor([[math.pi, math.pi / 2, 0.0]])
    off, known = tr.past_offsets(s, centre, yaw, poses[2], frames=3)
    assert off.shape == (1, 3, 3, 2) and known.tolist() == [[[False, True, True], [False, False, True], [False] * 3]]
    # A was 8 m and 4 m behind itself; B's yaw pi/2 (global -y here) points away from where it went: 1 m ahead
    assert torch.allclose(off[0, 0, 1:], torch.tensor([[-8.0, 0.0], [-4.0, 0.0]]), atol=1e-4)
    assert torch.allclose(off[0, 1, 2], torch.tensor([1.0, 0.0]), atol=1e-4)
    assert off[0, 0, 0].tolist() == off[0, 2].flatten().tolist()[:2] == [0.0, 0.0] and not off[0, 2].any()
    off2, known2 = tr.past_offsets(s, centre, yaw, poses[2], frames=1)  # the newest only
    assert torch.allclose(off2[0, :2, 0], torch.stack([off[0, 0, 2], off[0, 1, 2]])) and known2[0, :, 0].tolist() == [True, True, False]
