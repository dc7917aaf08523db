"""Perception stage, exported weights and --init: the detector is carried over exactly, mistakes are one line."""
import json
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).resolve().parent))  # fake_nuscenes

from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.checkpoint import load_checkpoint  # noqa: E402
from vip3d.cli import main  # noqa: E402
from vip3d.config import CPU_TINY, Stage, to_dict  # noqa: E402
from vip3d.data.dataset import scene_frames  # noqa: E402
from vip3d.errors import UserError  # noqa: E402
from vip3d.model import build_model  # noqa: E402
from vip3d.weights import MANIFEST, file_sha256, init_from_perception, is_perception_key  # noqa: E402

FAST = {"data": {"image_hw": [56, 100], "max_agents": 8, "max_polylines": 8},
        "model": {"head": {"cue_head": True, "keypoints": True}},
        "train": {"checkpoint_every": 2, "warmup_steps": 1, "val_every": 0}}


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    """A 3-step cpu-tiny perception run on the fake dataset, and its exported weights."""
    root = tmp_path_factory.mktemp("weights")
    make_fake_nuscenes(root / "ds")
    (root / "fast.json").write_text(json.dumps(FAST))
    assert main(["train", "--data", str(root / "ds"), "--preset", "cpu-tiny", "--config", str(root / "fast.json"),
                 "--stage", "perception", "--out", str(root / "run"), "--max-steps", "3"]) == 0
    assert main(["export-weights", "--checkpoint", str(root / "run" / "checkpoint.pt"),
                 "--out", str(root / "shipped" / "tiny.pt")]) == 0
    return root


def test_perception_stage_trains_a_single_frame_detector(perception):
    rows = [json.loads(line) for line in (perception / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3]
    assert all("cue" in r and "cls" in r and not any(k.startswith("traj") for k in r) for r in rows)
    model, cfg = load_checkpoint(perception / "run" / "checkpoint.pt")
    assert cfg.train.stage is Stage.PERCEPTION and cfg.data.clip_len == 1
    assert cfg.train.batch_size == CPU_TINY.train.batch_size * CPU_TINY.data.clip_len  # a clip's frames per step
    payload = torch.load(perception / "run" / "checkpoint.pt", weights_only=False)
    torch.manual_seed(0)  # the run's seed: its untrained parts are a fresh model's draw
    fresh = build_model(cfg.model).state_dict()
    decoder = [k for k in fresh if k.startswith("decoder.")]
    assert decoder and all(torch.equal(payload["model"][k], fresh[k]) for k in decoder)  # no trajectory training
    assert not torch.equal(payload["model"]["head.cue_branch.2.weight"], fresh["head.cue_branch.2.weight"])


def test_exported_weights_hold_the_perception_part_with_their_sha256(perception):
    path = perception / "shipped" / "tiny.pt"
    payload = torch.load(path, weights_only=False)
    assert payload["model"] and all(is_perception_key(k) for k in payload["model"])
    assert any(k.startswith("head.cue_branch") for k in payload["model"])
    assert (perception / "shipped" / MANIFEST).read_text() == f"{file_sha256(path)}  tiny.pt\n"


def test_init_carries_the_detector_over_exactly(perception, tmp_path):
    """A full ViP3D started from the weights gives the perception run's boxes, scores and cue logits."""
    det, cfg = load_checkpoint(perception / "run" / "checkpoint.pt")
    torch.manual_seed(5)
    full = build_model(replace(CPU_TINY.model, head=cfg.model.head)).eval()
    info = init_from_perception(full, perception / "shipped" / "tiny.pt")
    assert info["tensors"] > 0 and info["left_out"] == []
    frame = next(scene_frames(perception / "ds", "val", cfg.data))
    with torch.no_grad():
        a = det.forward_frame(frame, det.tracker.initial_state(1, torch.device("cpu")), predict=False)
        b = full.forward_frame(frame, full.tracker.initial_state(1, torch.device("cpu")), predict=False)
    for x, y in ((a.codes, b.codes), (a.logits, b.logits), (a.cues, b.cues), (a.quality, b.quality)):
        assert (x is None and y is None) or torch.equal(x, y)
    # the same through the command: --init writes init.json and trains on from there
    assert main(["train", "--data", str(perception / "ds"), "--preset", "cpu-tiny",
                 "--config", str(perception / "fast.json"), "--init", str(perception / "shipped" / "tiny.pt"),
                 "--out", str(tmp_path / "ft"), "--max-steps", "1"]) == 0
    assert json.loads((tmp_path / "ft" / "init.json").read_text())["sha256"] == info["sha256"]


def test_a_model_without_the_cue_head_leaves_it_out(perception):
    head = replace(CPU_TINY.model.head, keypoints=True)
    model = build_model(replace(CPU_TINY.model, head=head))
    info = init_from_perception(model, perception / "shipped" / "tiny.pt")
    assert info["left_out"] and all(k.startswith("head.cue_branch") for k in info["left_out"])


def test_mismatched_weights_are_one_line_naming_the_keys(perception, tmp_path, capsys):
    other = build_model(replace(CPU_TINY.model, head=replace(CPU_TINY.model.head, cue_head=True, keypoints=False)))
    with pytest.raises(UserError, match=r"other shapes for head\.layers\.0\.out_proj\.weight"):
        init_from_perception(other, perception / "shipped" / "tiny.pt")
    wider = build_model(replace(CPU_TINY.model, head=replace(CPU_TINY.model.head, cue_head=True, keypoints=True,
                                                             quality_branch=True)))
    with pytest.raises(UserError, match=r"missing head\.quality_branches\.0"):
        init_from_perception(wider, perception / "shipped" / "tiny.pt")
    # through the command: a run asking for a cue head from weights without one; exit 2, one line on stderr
    plain = replace(CPU_TINY, model=replace(CPU_TINY.model, head=replace(CPU_TINY.model.head, keypoints=True)))
    torch.save({"model": build_model(plain.model).state_dict(), "config": to_dict(plain)}, tmp_path / "plain.pt")
    assert main(["train", "--data", str(perception / "ds"), "--preset", "cpu-tiny", "--config",
                 str(perception / "fast.json"), "--init", str(tmp_path / "plain.pt"), "--out", str(tmp_path / "bad"),
                 "--max-steps", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "do not fit this model (missing head.cue_branch.0.bias" in err[0]
    assert not (tmp_path / "bad" / "checkpoint.pt").exists()


def test_init_takes_the_weights_architecture_and_drops_their_cue_head(perception, tmp_path):
    """cpu-small's preset starts from cpu-tiny weights: backbone and head are the weights', the rest the preset's."""
    from vip3d.config import CPU_SMALL
    from vip3d.train import with_perception_of
    _, wcfg = load_checkpoint(perception / "shipped" / "tiny.pt")
    cfg = with_perception_of(CPU_SMALL, wcfg)
    assert cfg.model.backbone == CPU_TINY.model.backbone and cfg.model.head.keypoints
    assert cfg.data.image_hw == wcfg.data.image_hw != CPU_SMALL.data.image_hw  # the images it learned on
    assert not cfg.model.head.cue_head and cfg.model.tracker == CPU_SMALL.model.tracker
    init_from_perception(build_model(cfg.model), perception / "shipped" / "tiny.pt")  # it fits


def test_a_damaged_shipped_file_is_refused_by_its_sha256(perception, tmp_path):
    folder = tmp_path / "copy"
    folder.mkdir()
    data = bytearray((perception / "shipped" / "tiny.pt").read_bytes())
    (folder / MANIFEST).write_text((perception / "shipped" / MANIFEST).read_text())
    data[len(data) // 2] ^= 0xFF
    (folder / "tiny.pt").write_bytes(bytes(data))
    model = build_model(replace(CPU_TINY.model, head=replace(CPU_TINY.model.head, cue_head=True, keypoints=True)))
    with pytest.raises(UserError, match="does not match"):
        init_from_perception(model, folder / "tiny.pt")
    (folder / "junk.pt").write_bytes(b"version https://git-lfs.github.com/spec/v1\n")
    with pytest.raises(UserError, match="not a vip3d perception weights file or checkpoint: torch cannot read it"):
        init_from_perception(model, folder / "junk.pt")


def test_resume_with_init_and_vip3d_on_a_detector_are_refused(perception, tmp_path, capsys):
    assert main(["train", "--data", str(perception / "ds"), "--preset", "cpu-tiny", "--resume",
                 "--init", str(perception / "shipped" / "tiny.pt"), "--out", str(perception / "run")]) == 2
    assert "drop --init" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(perception / "shipped" / "tiny.pt"), "--data", str(perception / "ds"),
                 "--split", "val", "--out", str(tmp_path / "r.json")]) == 2
    assert "--method detections" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(perception / "shipped" / "tiny.pt"), "--data", str(perception / "ds"),
                 "--split", "val", "--method", "detections", "--out", str(tmp_path / "r.json"),
                 "--no-progress"]) == 0


def _lrs(run: Path) -> list[float]:
    payload = torch.load(run / "checkpoint.pt", weights_only=False)
    return [g["lr"] for g in payload["optimizer"]["param_groups"]]


def test_init_trains_the_perception_part_at_its_lr_scale_and_a_resume_keeps_it(perception, tmp_path, capsys):
    weights, fast = str(perception / "shipped" / "tiny.pt"), str(perception / "fast.json")
    args = ["train", "--data", str(perception / "ds"), "--preset", "cpu-tiny", "--config", fast, "--max-steps", "4"]
    assert main([*args, "--init", weights, "--out", str(tmp_path / "ft"), "--init-lr-scale", "0.25",
                 "--max-minutes", "0"]) == 0  # stops at its first step, with a checkpoint
    rest, part = _lrs(tmp_path / "ft")
    assert part == pytest.approx(0.25 * rest) and rest > 0
    payload = torch.load(tmp_path / "ft" / "checkpoint.pt", weights_only=False)
    model = build_model(load_checkpoint(tmp_path / "ft" / "checkpoint.pt")[1].model)
    names = [n for n, _ in model.named_parameters()]
    sizes = [len(g["params"]) for g in payload["optimizer"]["param_groups"]]
    assert sizes == [sum(not is_perception_key(n) for n in names), sum(is_perception_key(n) for n in names)]
    assert json.loads((tmp_path / "ft" / "init.json").read_text())["lr_scale"] == 0.25
    assert main([*args, "--out", str(tmp_path / "ft"), "--resume"]) == 0  # the groups of init.json, not one rate
    rest, part = _lrs(tmp_path / "ft")
    assert part == pytest.approx(0.25 * rest)
    # the default is 0.1; from random weights there is one group
    assert main([*args, "--init", weights, "--out", str(tmp_path / "ft2"), "--max-steps", "1"]) == 0
    rest, part = _lrs(tmp_path / "ft2")
    assert part == pytest.approx(0.1 * rest)
    assert main([*args, "--out", str(tmp_path / "scratch"), "--max-steps", "1"]) == 0
    assert len(_lrs(tmp_path / "scratch")) == 1
    capsys.readouterr()
    for bad in (["--init-lr-scale", "0.1"], ["--init", weights, "--init-lr-scale", "nan"],
                ["--init", weights, "--init-lr-scale", "-1"]):
        assert main([*args, *bad, "--out", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--init-lr-scale" in err[0]
    assert not (tmp_path / "bad").exists()


def test_a_lamp_window_starts_fresh_detects_as_the_weights_and_trains_at_the_full_rate(perception, tmp_path):
    """Weights without HeadConfig.lamp_window into a model with it: its keys start from the model's own
    draw (init_from_perception's "fresh"), the boxes are the weights' exactly (its projection starts at
    zero), and a fine-tuning run trains it with the parts from scratch, at the full rate, on resume too."""
    det, cfg = load_checkpoint(perception / "run" / "checkpoint.pt")
    head = replace(cfg.model.head, lamp_window=1)
    torch.manual_seed(5)
    full = build_model(replace(CPU_TINY.model, head=head)).eval()
    info = init_from_perception(full, perception / "shipped" / "tiny.pt")
    window = sorted(k for k in full.state_dict() if ".lamp_window." in k)
    assert window and info["fresh"] == window and info["left_out"] == []
    frame = next(scene_frames(perception / "ds", "val", cfg.data))
    with torch.no_grad():
        a = det.forward_frame(frame, det.tracker.initial_state(1, torch.device("cpu")), predict=False)
        b = full.forward_frame(frame, full.tracker.initial_state(1, torch.device("cpu")), predict=False)
    assert torch.equal(a.codes, b.codes) and torch.equal(a.logits, b.logits) and torch.equal(a.cues, b.cues)
    # through the command: the window's parameters in the full-rate group, before and after a resume
    config = tmp_path / "window.json"
    config.write_text(json.dumps({**FAST, "model": {"head": {**FAST["model"]["head"], "lamp_window": 1}}}))
    args = ["train", "--data", str(perception / "ds"), "--preset", "cpu-tiny", "--config", str(config),
            "--out", str(tmp_path / "ft"), "--max-steps", "3"]
    assert main([*args, "--init", str(perception / "shipped" / "tiny.pt"), "--max-minutes", "0"]) == 0
    assert json.loads((tmp_path / "ft" / "init.json").read_text())["fresh"] == window
    for _ in range(2):
        payload = torch.load(tmp_path / "ft" / "checkpoint.pt", weights_only=False)
        model = build_model(load_checkpoint(tmp_path / "ft" / "checkpoint.pt")[1].model)
        names = [n for n, _ in model.named_parameters()]
        full_rate = [n for n in names if not is_perception_key(n) or ".lamp_window." in n]
        assert [len(g["params"]) for g in payload["optimizer"]["param_groups"]] == [len(full_rate),
                                                                                    len(names) - len(full_rate)]
        assert main([*args, "--resume"]) == 0
    trained = torch.load(tmp_path / "ft" / "checkpoint.pt", weights_only=False)["model"]
    layer_weights = [k for k in window if k.startswith("head.layers.") and k.endswith("lamp_window.weight")]
    assert layer_weights and all(torch.count_nonzero(trained[k]) for k in layer_weights)  # it learned


def test_a_lamp_target_starts_fresh_detects_as_the_weights_and_is_trained_by_the_perception_stage(perception, tmp_path):
    """Weights without HeadConfig.lamp_target into a model with it: the lamp map's keys are fresh and
    the boxes the weights' exactly (the map only feeds a loss); a perception run warm-started from the
    weights trains it through its image_lamp term."""
    det, cfg = load_checkpoint(perception / "run" / "checkpoint.pt")
    torch.manual_seed(5)
    full = build_model(replace(CPU_TINY.model, head=replace(cfg.model.head, lamp_target=True))).eval()
    info = init_from_perception(full, perception / "shipped" / "tiny.pt")
    lamp = sorted(k for k in full.state_dict() if ".lamp_cue." in k)
    assert lamp == ["image_aux.lamp_cue.bias", "image_aux.lamp_cue.weight"] and info["fresh"] == lamp
    frame = next(scene_frames(perception / "ds", "val", cfg.data))
    with torch.no_grad():
        a = det.forward_frame(frame, det.tracker.initial_state(1, torch.device("cpu")), predict=False)
        b = full.forward_frame(frame, full.tracker.initial_state(1, torch.device("cpu")), predict=False)
    assert torch.equal(a.codes, b.codes) and torch.equal(a.logits, b.logits)
    assert a.image.lamp is None and b.image.lamp.shape[2] == 9
    config = tmp_path / "lamp.json"
    config.write_text(json.dumps({**FAST, "model": {"head": {**FAST["model"]["head"], "lamp_target": True}}}))
    assert main(["train", "--data", str(perception / "ds"), "--preset", "cpu-tiny", "--config", str(config),
                 "--stage", "perception", "--init", str(perception / "shipped" / "tiny.pt"), "--init-lr-scale", "1",
                 "--out", str(tmp_path / "pt"), "--max-steps", "2"]) == 0
    rows = [json.loads(line) for line in (tmp_path / "pt" / "metrics.jsonl").read_text().splitlines()]
    assert all(r["image_lamp"] > 0 for r in rows)
    trained = torch.load(tmp_path / "pt" / "checkpoint.pt", weights_only=False)["model"]
    torch.manual_seed(0)  # the run's seed: the map's fresh draw
    drawn = build_model(load_checkpoint(tmp_path / "pt" / "checkpoint.pt")[1].model).state_dict()
    assert not torch.equal(trained["image_aux.lamp_cue.weight"], drawn["image_aux.lamp_cue.weight"])
