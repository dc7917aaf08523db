"""Config: presets, overriding from JSON / TOML, unknown keys named by path, cross-field checks."""
import re
from dataclasses import replace

import pytest

from vip3d.config import (CPU_SMALL, CPU_TINY, PAPER, BirthPass, BlockType, PredictionFrame, RuleScore,
                          TrainConfig, apply_set, changed_fields, from_dict, load_config, to_dict)
from vip3d.errors import UserError


def test_presets_have_the_documented_sizes():
    assert PAPER.model.backbone.block is BlockType.BOTTLENECK and PAPER.model.backbone.layers == (3, 4, 6, 3)
    assert (PAPER.model.head.num_layers, PAPER.model.head.num_queries, PAPER.model.head.hidden_dim) == (6, 300, 256)
    assert PAPER.model.prediction.hidden_dim == 128 and PAPER.data.image_hw == (900, 1600)
    assert CPU_SMALL.data.image_hw == (112, 400) and CPU_SMALL.data.crop_rows == (0.3, 0.8)
    assert CPU_SMALL.model.head.num_layers == 3 and CPU_SMALL.model.head.num_queries == 100
    rules, paper = CPU_SMALL.model.track_rules, PAPER.model.track_rules
    assert CPU_SMALL.model.head.quality_branch and rules.snap_radius_m == 5.0
    assert rules.miss_unsnapped and not paper.miss_unsnapped
    assert CPU_SMALL.model.head.nms_radius_m == 2.0 and PAPER.model.head.nms_radius_m == 0.0
    assert CPU_SMALL.train.track_erase == 0.2 and PAPER.train.track_erase == 0.0 == CPU_TINY.train.track_erase
    assert (rules.birth_pass, rules.rule_score, rules.birth_score, rules.miss_score) == \
        (BirthPass.SEPARATE, RuleScore.DETECTION, 0.45, 0.35)
    assert rules.merge_radius_m == rules.birth_suppress_m == 2.5
    assert (paper.birth_pass, paper.rule_score) == (BirthPass.JOINT, RuleScore.CLASS)
    assert not CPU_TINY.model.head.quality_branch and paper.snap_radius_m == 0.0
    assert paper.birth_score == 0.4 and paper.miss_score == 0.35
    assert paper.max_misses == 5 and PAPER.model.tracker.memory_bank_size == 4


def test_toml_and_json_override(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[model.head]\nnum_layers = 2\n[model.prediction]\nframe = "egocentric"\n[train]\nlr = 1\n')
    cfg = load_config(toml, CPU_TINY)
    assert cfg.model.head.num_layers == 2 and cfg.model.prediction.frame is PredictionFrame.EGOCENTRIC
    assert cfg.train.lr == 1.0 and isinstance(cfg.train.lr, float)
    js = tmp_path / "c.json"
    js.write_text('{"data": {"image_hw": [56, 100]}}')
    assert load_config(js, CPU_TINY).data.image_hw == (56, 100)


@pytest.mark.parametrize("text, message", [
    ('{"model": {"head": {"num_layer": 2}}}', "unknown config key 'model.head.num_layer'"),
    ('{"trian": {}}', "unknown config key 'trian'"),
    ('{"model": {"prediction": {"frame": "sideways"}}}', "'sideways' is not one of"),
    ('{"model": {"head": {"num_layers": "two"}}}', "'model.head.num_layers' must be int"),
    ('{"model": {"track_rules": {"miss_score": 0.5}}}', "miss_score <= birth_score"),
    ('{"model": {"map": {"hidden_dim": 48}}}', "map.hidden_dim 48 != prediction.hidden_dim 32"),
    ('{"model": {"track_rules": {"snap_radius_m": 5}, "head": {"num_proposals": 0}}}', "needs head.num_proposals > 0"),
    ('{"model": {"track_rules": {"snap_radius_m": -1}}}', "snap_radius_m must be >= 0"),
    ('{"model": {"track_rules": {"miss_unsnapped": true}}}', "miss_unsnapped needs snap_radius_m > 0"),
    ('{"model": {"tracker": {"birth_score": 0.5}}}',
     "unknown config key 'model.tracker.birth_score' (it moved to 'model.track_rules.birth_score')"),
    ('{"train": {"track_erase": 1.0}}', "track_erase must be in [0, 1)"),
    ('{"train": {"track_insert": 0.1}}', "unknown config key 'train.track_insert' (removed: this version always uses 0.0"),
    ('{"model": {"track_rules": {"birth_pass": "twice"}}}', "'twice' is not one of ['joint', 'separate']"),
    ('{"model": {"track_rules": {"merge_radius_m": -1}}}', "merge_radius_m must be >= 0"),
    ('{"model": {"track_rules": {"reid_radius_m": -0.5}}}', "reid_radius_m must be >= 0"),
    ('{"model": {"track_rules": {"rule_score": "quality"}}}', "'quality' is not one of ['class', 'detection']"),
    ('{"model": {"track_rules": {"reported_velocity": "gps"}}}', "'gps' is not one of ['regressed', 'motion']"),
    ('{"model": {"prediction": {"motion_input_frames": -1}}}', "motion_input_frames must be in 0..4"),
    ('{"model": {"prediction": {"motion_input_frames": 5}}}', "motion_input_frames must be in 0..4"),
    ('{"model": {"prediction": {"goal": {"num_random": 0}}}}', "GoalDecoderConfig: need num_random >= 1"),
    ('{"model": {"prediction": {"heatmap": {"resolution_m": 0}}}}', "HeatmapDecoderConfig: need 0 < resolution_m"),
    ('{"train": {"weight_decay": "abc"}}', "config key 'train.weight_decay' must be a number, got 'abc'"),
    ('{"train": {"grad_clip_norm": "abc"}}', "config key 'train.grad_clip_norm' must be a number, got 'abc'"),
    ('{"train": {"lr": "fast"}}', "config key 'train.lr' must be a number, got 'fast'"),
    ('{"train": {"lr": true}}', "config key 'train.lr' must be a number, got True"),
    ('{"train": {"lr": NaN}}', "config key 'train.lr' must be a finite number, got nan"),
    ('{"train": {"weight_decay": Infinity}}', "config key 'train.weight_decay' must be a finite number, got inf"),
    ('{"data": {"crop_rows": [0.3, NaN]}}', "config key 'data.crop_rows' must be a finite number, got nan"),
])
def test_bad_config_files_name_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(UserError, match=re.escape(message)) as err:
        load_config(path, CPU_TINY)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


@pytest.mark.parametrize("name, text, message", [
    ("bad.json", '{"train": {"lr": "fast"}}', "config key 'train.lr' must be a number, got 'fast'"),
    ("bad.json", '{"train": {"lr": NaN}}', "config key 'train.lr' must be a finite number, got nan"),
    ("bad.toml", "[train]\nlr = nan\n", "config key 'train.lr' must be a finite number, got nan"),
    ("bad.json", '{"train": {"weight_decay": "abc"}}', "config key 'train.weight_decay' must be a number, got 'abc'"),
    ("bad.json", '{"train": {"grad_clip_norm": "abc"}}',
     "config key 'train.grad_clip_norm' must be a number, got 'abc'"),
    ("folder.json", None, "is a folder; give a .json or .toml config file"),
])
def test_bad_config_on_the_command_line_is_one_line_and_exit_2(tmp_path, capsys, name, text, message):
    from vip3d.cli import main

    path = tmp_path / name
    if text is None:
        path.mkdir()
    else:
        path.write_text(text)
    # the dataset folder only has to exist: the config is read before any data
    assert main(["train", "--data", str(tmp_path), "--preset", "cpu-tiny", "--config", str(path),
                 "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.splitlines() == [f"vip3d train: error: {path}: {message}"]
    assert not (tmp_path / "run").exists()


def test_round_trip_through_dict():
    for preset in (CPU_TINY, CPU_SMALL, PAPER):
        assert from_dict(to_dict(preset)) == preset
        assert from_dict(changed_fields(preset)) == preset


def test_changed_fields_are_those_off_their_defaults():
    cfg = replace(CPU_TINY, train=replace(CPU_TINY.train, lr=1e-3))
    changed = changed_fields(cfg)
    assert changed["train"]["lr"] == 1e-3 and changed["name"] == "cpu-tiny"
    assert "val_clips" in changed["train"] and "num_workers" not in changed["train"]  # at its default (0)
    assert "track_rules" not in changed["model"]  # cpu-tiny keeps the default rules
    assert changed_fields(replace(cfg, train=replace(cfg.train, lr=TrainConfig().lr)))["train"].get("lr") is None


def test_a_checkpoint_config_from_before_a_field_keeps_the_old_behaviour():
    # cpu-small turns on fields that were added later (the separate birth pass, detection-score rules,
    # merging, the quality branch); a checkpoint written before them must not pick them up
    old = to_dict(CPU_SMALL)
    for key in ("birth_pass", "rule_score", "merge_radius_m"):
        del old["model"]["track_rules"][key]
    del old["model"]["head"]["quality_branch"]
    cfg = from_dict(old)
    rules = cfg.model.track_rules
    assert (rules.birth_pass, rules.rule_score, rules.merge_radius_m) == (BirthPass.JOINT, RuleScore.CLASS, 0.0)
    assert cfg.model.head.quality_branch is False
    # every field the checkpoint does hold keeps its value
    assert rules.birth_score == CPU_SMALL.model.track_rules.birth_score == 0.45
    assert rules.snap_radius_m == 5.0 and cfg.data == CPU_SMALL.data and cfg.name == "cpu-small"
    assert cfg.model.backbone == CPU_SMALL.model.backbone and cfg.train.track_erase == 0.2


#: to_dict(CPU_SMALL) as main wrote it before the track rules moved (commit 6c38e7a): a checkpoint's config
OLD_CPU_SMALL = {
    "name": "cpu-small",
    "model": {"backbone": {"block": "basic", "layers": [1, 1, 1, 1], "widths": [32, 64, 128, 256], "stem_channels": 32,
                           "norm": "group", "out_stages": [0, 1, 2, 3]},
              "head": {"hidden_dim": 128, "num_layers": 3, "num_heads": 8, "ffn_dim": 256, "num_queries": 100,
                       "grid_init": True, "pc_range": [-51.2, -51.2, -1.0, 51.2, 51.2, 3.0], "num_classes": 2,
                       "dropout": 0.0, "image_aux": True, "num_proposals": 32, "quality_branch": True,
                       "nms_radius_m": 2.0, "cue_head": False, "keypoints": False, "learned_keypoints": 2},
              "tracker": {"memory_bank_size": 4, "birth_score": 0.45, "miss_score": 0.35, "max_misses": 5,
                          "max_tracks": 100, "birth_suppress_m": 2.5, "displacement_weight": 0.0, "snap_radius_m": 5.0,
                          "snap_min_peak": 0.1, "miss_unsnapped": True, "birth_pass": "separate",
                          "merge_radius_m": 2.5, "rule_score": "detection", "reid_radius_m": 0.0, "motion_frames": 4,
                          "motion_min_speed_mps": 0.5, "reported_velocity": "regressed"},
              "map": {"enabled": True, "vector_features": 8, "hidden_dim": 64, "subgraph_layers": 3,
                      "global_layers": 1, "num_heads": 4},
              "prediction": {"decoder": "regression", "frame": "allocentric", "hidden_dim": 64, "num_modes": 6,
                             "future_steps": 12, "detach_pose": True, "frame_heading": "box",
                             "motion_input_frames": 0},
              "image_precision": "auto"},
    "data": to_dict(CPU_SMALL.data),
    "train": {"batch_size": 1, "lr": 0.0004, "weight_decay": 0.01, "warmup_steps": 200, "max_steps": 4200,
              "min_lr_ratio": 0.05, "grad_clip_norm": 10.0, "checkpoint_every": 200, "val_every": 500,
              "val_clips": 8, "num_workers": 0, "history_frames": 0, "track_erase": 0.2, "track_insert": 0.0,
              "loss": {"cls": 2.0, "box": 0.25, "traj": 0.5, "traj_mode": 0.5,
                       "box_component_weights": [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2],
                       "focal_alpha": 0.25, "focal_gamma": 2.0, "aux_layers": True, "match_cls": 2.0,
                       "match_box": 0.25, "image_heat": 1.0, "image_depth": 1.0, "image_offset": 1.0,
                       "quality": 1.0, "quality_scale_m": 1.0, "cue": 1.0},
              "stage": "full"},
}


def test_a_checkpoint_written_before_the_rules_moved_loads_as_the_preset():
    assert from_dict(OLD_CPU_SMALL) == CPU_SMALL
    # the experiment grid's hash input keeps the old paths: the committed cells are found again
    assert changed_fields(CPU_SMALL)["model"]["tracker"] == {
        "birth_score": 0.45, "max_tracks": 100, "birth_suppress_m": 2.5, "snap_radius_m": 5.0, "miss_unsnapped": True,
        "birth_pass": "separate", "merge_radius_m": 2.5, "rule_score": "detection"}


@pytest.mark.parametrize("key, value, name", [
    ("history_frames", 3, "train.history_frames"), ("track_insert", 0.3, "train.track_insert")])
def test_a_checkpoint_holding_a_deleted_option_on_is_refused_naming_it(key, value, name):
    old = {**OLD_CPU_SMALL, "train": {**OLD_CPU_SMALL["train"], key: value}}
    with pytest.raises(UserError, match=re.escape(f"config key '{name}' = {value!r} was removed")):
        from_dict(old)


def test_set_items_are_typed_and_checked_like_the_config_file():
    cfg = apply_set(CPU_TINY, ["train.lr=2e-4", "model.track_rules.birth_pass=separate", "data.image_hw=[56, 100]",
                               "model.head.quality_branch=true", 'model.prediction.decoder="goal"',
                               "model.prediction.goal.num_random=64"])
    assert cfg.train.lr == 2e-4 and cfg.model.track_rules.birth_pass is BirthPass.SEPARATE
    assert cfg.data.image_hw == (56, 100) and cfg.model.head.quality_branch is True
    assert cfg.model.prediction.goal.num_random == 64 and cfg.model.prediction.decoder.value == "goal"
    assert apply_set(CPU_TINY, []) is CPU_TINY


@pytest.mark.parametrize("item, message", [
    ("train.lrr=1", "--set: unknown config key 'train.lrr'"),
    ("train.lr=fast", "--set: config key 'train.lr' must be a number, got 'fast'"),
    ("model.track_rules.birth_pass=twice", "--set: config key 'model.track_rules.birth_pass': 'twice' is not one of"),
    ("train.lr", "--set 'train.lr': give KEY=VALUE"),
    ("model.head=3", "--set: config key 'model.head' must be a table/object"),
])
def test_a_bad_set_item_is_one_line_and_exit_2(tmp_path, capsys, item, message):
    from vip3d.cli import main

    assert main(["train", "--data", str(tmp_path), "--preset", "cpu-tiny", "--set", item,
                 "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vip3d train: error: {message}")
    assert not (tmp_path / "run").exists()
