"""benchmarks/track_rules.py: which configurations it runs on a checkpoint's track rules (each rule
put back to the paper's alone, skipped where already off; the paper's tracker; the threshold sweep),
and one end-to-end run on the fake dataset (slow)."""
import json
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from vip3d.config import CPU_TINY, BirthPass, RuleScore, TrackRulesConfig, apply_set

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("track_rules")


def test_configurations_toggle_the_rules_that_are_on_and_skip_those_already_off(bench):
    rules = TrackRulesConfig(birth_pass=BirthPass.SEPARATE, birth_score=0.5, miss_score=0.3, snap_radius_m=3.0,
                             reid_radius_m=1.0)
    configs, skipped = bench.configurations(rules, thresholds=((0.5, 0.3), (0.6, 0.4)))
    assert configs == [
        ("as trained", {}),
        ("no snap", {"snap_radius_m": 0.0, "miss_unsnapped": False}),
        ("no birth_pass", {"birth_pass": BirthPass.JOINT}),
        ("no reid_radius", {"reid_radius_m": 0.0}),
        ("paper's tracker", {"birth_pass": BirthPass.JOINT, "birth_score": 0.4, "miss_score": 0.35,
                             "snap_radius_m": 0.0, "reid_radius_m": 0.0}),
        ("birth / miss 0.6 / 0.4", {"birth_score": 0.6, "miss_score": 0.4}),  # 0.5 / 0.3 is the trained pair
    ]
    assert skipped == ["miss_unsnapped", "rule_score", "merge_radius", "birth_suppress", "reported_velocity"]


def test_the_paper_s_rules_leave_only_the_sweep_and_every_change_is_a_valid_set(bench):
    configs, skipped = bench.configurations(TrackRulesConfig())
    assert [name for name, _ in configs] == ["as trained", "birth / miss 0.25 / 0.2", "birth / miss 0.35 / 0.3",
                                             "birth / miss 0.55 / 0.45"]
    assert skipped[-1] == "paper's tracker" and len(skipped) == len(bench.RULES) + 1
    # the cpu-small preset's rules: each configuration goes through `vip3d predict --set` to the rules it names
    trained = replace(TrackRulesConfig(), birth_pass=BirthPass.SEPARATE, rule_score=RuleScore.DETECTION,
                      birth_score=0.45, snap_radius_m=5.0, miss_unsnapped=True, merge_radius_m=2.5,
                      birth_suppress_m=2.5)
    cfg = replace(CPU_TINY, model=replace(CPU_TINY.model, track_rules=trained))
    for name, change in bench.configurations(trained)[0]:
        assert apply_set(cfg, list(bench.set_items(change))).model.track_rules == replace(trained, **change), name
    assert bench.set_items({"birth_pass": BirthPass.JOINT, "miss_unsnapped": False, "snap_radius_m": 0.0}) == (
        "model.track_rules.birth_pass=joint", "model.track_rules.miss_unsnapped=false",
        "model.track_rules.snap_radius_m=0.0")
    paper = dict(bench.configurations(trained)[0])["paper's tracker"]
    assert replace(trained, **paper) == TrackRulesConfig()


@pytest.mark.slow
def test_benchmark_runs_end_to_end_on_the_fake_dataset(bench, tmp_path, capsys):
    import torch

    sys.path.insert(0, str(REPO / "tests" / "vip3d"))
    from fake_nuscenes import make_fake_nuscenes

    from vip3d.config import to_dict
    from vip3d.model import build_model

    root = make_fake_nuscenes(tmp_path / "ds")
    rules = replace(CPU_TINY.model.track_rules, birth_score=0.0, miss_score=0.0, merge_radius_m=2.0)
    cfg = replace(CPU_TINY, model=replace(CPU_TINY.model, track_rules=rules))
    torch.manual_seed(0)
    torch.save({"model": build_model(cfg.model).state_dict(), "config": to_dict(cfg)}, tmp_path / "ckpt.pt")
    out = tmp_path / "bench.json"
    assert bench.main(["--checkpoint", str(tmp_path / "ckpt.pt"), "--data", str(root), "--split", "val",
                       "--configs", "as trained", "no merge_radius", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert list(rows) == ["as trained", "no merge_radius"]
    assert rows["no merge_radius"]["set"] == ["model.track_rules.merge_radius_m=0.0"]
    # merging only removes tracks: without it at least as many boxes
    assert rows["no merge_radius"]["num_pred"] >= rows["as trained"]["num_pred"]
    table = capsys.readouterr().out
    assert "merge_radius" not in [line.split(":")[0] for line in table.splitlines() if "skipped" in line]
    assert "| no merge_radius |" in table
