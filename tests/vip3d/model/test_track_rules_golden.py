"""The track rules moved out of the query tracker (vip3d/model/track_rules.py) give the same tracks.

A seeded cpu-tiny model with spread-out class scores streams 8 synthetic frames under each rule
variant; the reported ids, labels and boxes (to the centimetre) must equal those recorded on main
before the move (commit 6c38e7a, the rules then in ``QueryTracker``); the bytes of every reported
tensor were equal too before issue 38's sampler. Each variant differs from another in one rule, and their
hashes differ, so each rule took part.
"""
import hashlib
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from vip3d_synthetic import make_frame  # noqa: E402

from vip3d.config import CPU_TINY, from_dict, to_dict  # noqa: E402
from vip3d.inference import StreamingInference  # noqa: E402
from vip3d.model import build_model  # noqa: E402

# the rules in the old key layout (model.tracker.*), which from_dict maps to model.track_rules.*
BASE = dict(birth_score=0.45, miss_score=0.35, birth_suppress_m=2.5, snap_radius_m=5.0, miss_unsnapped=True,
            birth_pass="separate", merge_radius_m=2.5, rule_score="detection")
JOINT = dict(birth_pass="joint", rule_score="class", miss_unsnapped=False)
#: variant -> (rules over BASE, "sha256[:16] of the bytes, of ids + labels + boxes in cm, reported boxes per frame")
GOLDEN = {
    "cpu-small-rules": ({},
        "1566186e76c4dd1a a64564efe08cc615 12,3,4,16,3,3,13,1"),
    "joint-class": (JOINT,
        "b02d6c486f7cdb23 8e3976caf4792a6e 13,14,18,26,21,23,32,29"),
    "joint-class-velocity": ({**JOINT, "displacement_weight": 0.5, "reported_velocity": "motion"},
        "047e64891bc49cb8 8e3976caf4792a6e 13,14,18,26,21,23,32,29"),
    "joint-class-reid": ({**JOINT, "reid_radius_m": 4.0},
        "dd9e8db76d14ea1f 21d1ee935299db9e 13,14,18,26,23,24,32,28"),
    "joint-class-no-merge": ({**JOINT, "merge_radius_m": 0.0},
        "453cbc6dee9c3a82 87bc1e04a155a105 13,14,18,27,22,24,32,29"),
    "no-snap": ({"snap_radius_m": 0.0, "miss_unsnapped": False},
        "eff5c7b6e7b62109 948341997564e984 12,14,16,28,25,21,36,31"),
    "no-suppress": ({"birth_suppress_m": 0.0},
        "4f7ef67af1f90e86 cfb9b58eae3d7d43 12,13,14,16,12,11,14,11"),
}


def _stream_hash(rules: dict) -> str:
    torch.manual_seed(0)
    old = to_dict(CPU_TINY)
    old["model"]["head"]["quality_branch"] = True
    old["model"].pop("track_rules")
    tracker = {**old["model"]["tracker"], **BASE, **rules}
    old["model"]["tracker"] = tracker
    cfg = from_dict(old)
    model = build_model(cfg.model)
    g = torch.Generator().manual_seed(1)
    for branch in model.head.cls_branches:  # scores spread over (0, 1) so every rule has work
        branch[-1].weight.data = torch.randn(branch[-1].weight.shape, generator=g) * 0.5
        branch[-1].bias.data.zero_()
    stream = StreamingInference(model, cfg)
    h, d, counts = hashlib.sha256(), hashlib.sha256(), []
    for k in range(8):
        p = stream.step(make_frame(k))
        counts.append(len(p))
        for t in (p.boxes, p.scores, p.labels, p.track_ids, p.trajectories, p.traj_scores, p.query_features):
            h.update(t.detach().contiguous().numpy().tobytes())
        for t in (p.labels, p.track_ids, (p.boxes.double() * 100).round().long()):
            d.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()[:16], d.hexdigest()[:16] + " " + ",".join(map(str, counts))


@pytest.mark.parametrize("variant", GOLDEN)
def test_tracks_are_those_of_main_before_the_move(variant):
    torch.set_num_threads(1)
    rules, expected = GOLDEN[variant]
    _full, rounded = expected.split(" ", 1)
    _, got_rounded = _stream_hash(rules)
    assert got_rounded == rounded  # ids, labels, boxes to the centimetre: the same on any CPU
    # The bytes of every tensor (``full``) were equal too until issue 38's DETR3D sampler, which sums
    # the same bilinear taps in another order (float rounding); they stay in GOLDEN as the record.
