"""Config: presets, overriding from JSON / TOML, unknown keys named by path, cross-field checks."""
import re
from dataclasses import replace

import pytest

from vip3d.config import (CPU_SMALL, CPU_TINY, PAPER, BlockType, PredictionFrame, TrainConfig, changed_fields,
                          from_dict, load_config, to_dict)
from vip3d.errors import UserError


def test_presets_have_the_documented_sizes():
    assert PAPER.model.backbone.block is BlockType.BOTTLENECK and PAPER.model.backbone.layers == (3, 4, 6, 3)
    assert (PAPER.model.head.num_layers, PAPER.model.head.num_queries, PAPER.model.head.hidden_dim) == (6, 300, 256)
    assert PAPER.model.prediction.hidden_dim == 128 and PAPER.data.image_hw == (900, 1600)
    assert CPU_SMALL.data.image_hw == (112, 400) and CPU_SMALL.data.crop_rows == (0.3, 0.8)
    assert CPU_SMALL.model.head.num_layers == 3
    assert CPU_SMALL.model.head.num_queries == 100 and CPU_SMALL.model.head.grid_init
    assert CPU_SMALL.model.head.quality_branch and CPU_SMALL.model.tracker.snap_radius_m == 5.0
    assert CPU_SMALL.model.tracker.miss_unsnapped and not PAPER.model.tracker.miss_unsnapped
    assert CPU_SMALL.model.head.nms_radius_m == 2.0 and PAPER.model.head.nms_radius_m == 0.0
    assert CPU_SMALL.train.track_erase == 0.2 and PAPER.train.track_erase == 0.0 == CPU_TINY.train.track_erase
    assert CPU_SMALL.train.track_insert == PAPER.train.track_insert == 0.0
    tracker = CPU_SMALL.model.tracker
    assert (tracker.birth_pass, tracker.rule_score, tracker.birth_score, tracker.miss_score) == \
        ("separate", "detection", 0.45, 0.35)
    assert tracker.merge_radius_m == tracker.birth_suppress_m == 2.5
    assert (PAPER.model.tracker.birth_pass, PAPER.model.tracker.rule_score) == ("joint", "class")
    assert not CPU_TINY.model.head.quality_branch and PAPER.model.tracker.snap_radius_m == 0.0
    assert PAPER.model.tracker.birth_score == 0.4 and PAPER.model.tracker.miss_score == 0.35
    assert PAPER.model.tracker.max_misses == 5 and PAPER.model.tracker.memory_bank_size == 4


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
    ('{"model": {"tracker": {"miss_score": 0.5}}}', "miss_score <= birth_score"),
    ('{"model": {"map": {"hidden_dim": 48}}}', "map.hidden_dim 48 != prediction.hidden_dim 32"),
    ('{"model": {"tracker": {"snap_radius_m": 5}, "head": {"num_proposals": 0}}}', "needs head.num_proposals > 0"),
    ('{"model": {"tracker": {"snap_radius_m": -1}}}', "snap_radius_m >= 0"),
    ('{"model": {"tracker": {"miss_unsnapped": true}}}', "miss_unsnapped needs snap_radius_m > 0"),
    ('{"train": {"loss": {"quality_scale_m": 0}}}', "quality_scale_m must be > 0"),
    ('{"train": {"track_erase": 1.0}}', "track_erase must be in [0, 1)"),
    ('{"train": {"track_insert": -0.1}}', "track_insert must be in [0, 1]"),
    ('{"model": {"tracker": {"birth_pass": "twice"}}}', "birth_pass must be 'joint' or 'separate'"),
    ('{"model": {"tracker": {"merge_radius_m": -1}}}', "merge_radius_m must be >= 0"),
    ('{"model": {"tracker": {"reid_radius_m": -0.5}}}', "reid_radius_m must be >= 0"),
    ('{"model": {"tracker": {"rule_score": "quality"}}}', "rule_score must be 'class' or 'detection'"),
    ('{"model": {"prediction": {"frame_heading": "gps"}}}', "frame_heading must be one of box, motion, got 'gps'"),
    ('{"model": {"tracker": {"motion_min_speed_mps": -1}}}', "motion_min_speed_mps must be >= 0"),
    ('{"model": {"tracker": {"motion_frames": 0}}}', "motion_frames must be >= 1"),
    ('{"model": {"tracker": {"reported_velocity": "gps"}}}', "reported_velocity must be 'regressed' or 'motion'"),
    ('{"model": {"prediction": {"motion_input_frames": -1}}}', "motion_input_frames must be >= 0, got -1"),
    ('{"model": {"prediction": {"motion_input_frames": 5}}}', "motion_input_frames 5 > tracker.motion_frames 4"),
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
    assert "history_frames" not in changed["train"]  # at its default (0) in cpu-tiny
    assert "reid_radius_m" not in changed["model"]["tracker"]
    assert changed_fields(replace(cfg, train=replace(cfg.train, lr=TrainConfig().lr)))["train"].get("lr") is None


def test_a_checkpoint_config_from_before_a_field_keeps_the_old_behaviour():
    # cpu-small turns on fields that were added later (the separate birth pass, detection-score rules,
    # merging, the quality branch); a checkpoint written before them must not pick them up
    old = to_dict(CPU_SMALL)
    for key in ("birth_pass", "rule_score", "merge_radius_m"):
        del old["model"]["tracker"][key]
    del old["model"]["head"]["quality_branch"]
    del old["train"]["track_insert"]
    cfg = from_dict(old)
    tracker = cfg.model.tracker
    assert (tracker.birth_pass, tracker.rule_score, tracker.merge_radius_m) == ("joint", "class", 0.0)
    assert cfg.model.head.quality_branch is False and cfg.train.track_insert == 0.0
    # every field the checkpoint does hold keeps its value
    assert tracker.birth_score == CPU_SMALL.model.tracker.birth_score == 0.45
    assert tracker.snap_radius_m == 5.0 and cfg.data == CPU_SMALL.data and cfg.name == "cpu-small"
    assert cfg.model.backbone == CPU_SMALL.model.backbone and cfg.train.track_erase == 0.2
