"""`vip3d predict`: ego -> global conversion by hand, and an online run of a tiny untrained model."""
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.config import CPU_TINY  # noqa: E402
from vip3d.global_frame import ego_to_global  # noqa: E402


def test_ego_to_global_by_hand():
    # ego at (100, 200, 0) heading north (yaw 90 deg)
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [100.0, 200.0, 0.0]
    boxes = np.array([[1.0, 0.0, 0.5, 2.0, 4.0, 1.5, 0.0, 1.0, 0.0]])  # 1 m ahead, facing ego +x
    trajs = np.array([[[[2.0, 0.0], [2.0, 1.0]]]])  # (1, 1, 2, 2)
    tr, size, rot, vel, tj = ego_to_global(boxes, trajs, T)
    np.testing.assert_allclose(tr, [[100.0, 201.0, 0.5]], atol=1e-12)
    np.testing.assert_allclose(size, [[2.0, 4.0, 1.5]])
    np.testing.assert_allclose(rot, [[math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]], atol=1e-12)
    np.testing.assert_allclose(vel, [[0.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(tj, [[[[100.0, 202.0], [99.0, 202.0]]]], atol=1e-12)
    empty = ego_to_global(np.zeros((0, 9)), np.zeros((0, 3, 12, 2)), T)
    assert empty[0].shape == (0, 3) and empty[4].shape == (0, 3, 12, 2)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny untrained model whose every query is reported (birth and miss score 0)."""
    from vip3d.config import CPU_TINY, to_dict
    from vip3d.model import build_model

    tmp = tmp_path_factory.mktemp("predict")
    root = make_fake_nuscenes(tmp / "ds")
    cfg = replace(CPU_TINY, model=replace(CPU_TINY.model, track_rules=replace(CPU_TINY.model.track_rules, birth_score=0.0,
                                                                           miss_score=0.0)))
    torch.manual_seed(0)
    model = build_model(cfg.model)
    ckpt = tmp / "checkpoint.pt"
    torch.save({"model": model.state_dict(), "config": to_dict(cfg)}, ckpt)
    return root, ckpt, tmp


def test_predict_writes_every_sample_in_the_global_frame(tiny_run):
    from vip3d.checkpoint import load_checkpoint
    from vip3d.cli import main
    from vip3d.data.dataset import scene_frames
    from vip3d.data.nuscenes_reader import NuScenesReader
    from vip3d.inference import StreamingInference

    root, ckpt, tmp = tiny_run
    out = tmp / "results.json"
    torch.set_num_threads(1)
    assert main(["predict", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(out), "--no-progress"]) == 0
    data = json.loads(out.read_text())
    reader = NuScenesReader(root)
    tokens = list(reader.scene("scene-0001").sample_tokens)
    assert sorted(data["results"]) == sorted(tokens) and data["meta"]["method"] == "vip3d"
    first = data["results"][tokens[0]]
    assert len(first) == CPU_TINY.model.head.num_newborn  # every newborn query is born at birth score 0
    assert np.array(first[0]["trajectories"]).shape == (3, 12, 2)
    # Track ids carry over: the ids of frame 0 are still there at frame 1 (miss score 0: nobody dies)
    ids0 = {r["tracking_id"] for r in first}
    assert ids0 <= {r["tracking_id"] for r in data["results"][tokens[1]]}
    # Same numbers as running StreamingInference by hand and converting with the sample's ego pose
    model, cfg = load_checkpoint(ckpt)
    stream = StreamingInference(model, cfg)
    frame = next(iter(scene_frames(reader, "val", cfg.data)))
    pred = stream.step(frame)
    T = reader.sample(tokens[0]).T_global_ego
    expect = pred.boxes[:, :3].double().numpy() @ T[:3, :3].T + T[:3, 3]
    got = np.array([r["translation"] for r in first])
    np.testing.assert_allclose(got, expect, atol=1e-4)
    assert all(r["detection_name"] in ("car", "pedestrian") and r["tracking_name"] == r["detection_name"] for r in first)
    assert not list(tmp.glob(".results.json.*"))


def test_predict_then_eval(tiny_run, capsys):
    from vip3d.cli import main

    root, ckpt, tmp = tiny_run
    out = tmp / "results_eval.json"
    assert main(["predict", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(out), "--no-progress"]) == 0
    assert main(["eval", "--results", str(out), "--data", str(root), "--future-steps", "2", "--no-progress",
                 "--out", str(tmp / "m.json")]) == 0
    m = json.loads((tmp / "m.json").read_text())
    c = m["per_class"]["vehicle"]["counts"]
    assert c["num_gt"] == 10 and c["num_pred"] > 0  # an untrained model: numbers, not quality


def test_unknown_method_and_missing_predictor_are_user_errors(tiny_run):
    from vip3d.errors import UserError
    from vip3d.predict import PredictRun

    root, ckpt, tmp = tiny_run
    with pytest.raises(UserError, match="unknown method"):
        PredictRun(ckpt, root, tmp / "x.json", method="magic")
    with pytest.raises(UserError, match="needs --predictor"):
        PredictRun(ckpt, root, tmp / "x.json", method="traditional-kf")


@pytest.mark.parametrize("kind, message", [
    ("random", "not a vip3d checkpoint: torch cannot read it ("),
    ("truncated", "not a vip3d checkpoint: torch cannot read it (PytorchStreamReader failed reading zip archive"),
    ("list", "not a vip3d checkpoint: it holds a list, not a checkpoint's dict"),
    ("no config", "not a vip3d checkpoint: it lacks 'config'"),
    ("code", "refused, not loaded: a vip3d checkpoint holds only tensors and plain data, this file asks for "
             "exec; nothing in it was run"),
])
def test_damaged_checkpoint_is_one_line_naming_it(tiny_run, tmp_path, capsys, kind, message):
    from hostile_files import write_code_running_checkpoint

    from vip3d.cli import main

    root, ckpt, _ = tiny_run
    bad = tmp_path / "bad.pt"
    marker = tmp_path / "code-ran"
    if kind == "code":
        write_code_running_checkpoint(bad, marker)
    elif kind == "random":
        bad.write_bytes(np.random.default_rng(0).bytes(4000).replace(b"P", b"Q"))  # not a zip's 'PK' magic
    elif kind == "truncated":
        bad.write_bytes(ckpt.read_bytes()[:3000])
    else:
        torch.save([1, 2, 3] if kind == "list" else {"model": {}}, bad)
    out = tmp_path / "r.json"
    assert main(["predict", "--checkpoint", str(bad), "--data", str(root), "--out", str(out), "--no-progress"]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(f"vip3d predict: error: {bad}: {message}")
    assert not out.exists() and not marker.exists()


@pytest.mark.parametrize("device, message", [
    ("bogus", "unknown torch device 'bogus'; use cpu or cuda (cuda:N for the N-th GPU)"),
    ("cuda:99", "device 'cuda:99' is not available here"),
])
def test_bad_device_is_named_not_blamed_on_the_checkpoint(tiny_run, tmp_path, capsys, device, message):
    from vip3d.cli import main

    root, ckpt, _ = tiny_run
    assert main(["predict", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(tmp_path / "r.json"),
                 "--no-progress", "--device", device]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(f"vip3d predict: error: {message}") and "checkpoint" not in line


def test_out_under_a_file_or_a_folder_is_one_line_before_the_run(tiny_run, tmp_path, capsys):
    from vip3d.cli import main

    root, ckpt, _ = tiny_run
    (tmp_path / "afile").write_text("")
    args = ["predict", "--checkpoint", str(ckpt), "--data", str(root), "--no-progress"]
    out = tmp_path / "afile" / "r.json"
    assert main([*args, "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"vip3d predict: error: --out {out}: {tmp_path / 'afile'} is a file, not a folder"]
    assert main([*args, "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.splitlines() == [f"vip3d predict: error: --out {tmp_path} is a folder; give a file name"]


def test_detections_method_reports_every_query_above_the_floor_frame_by_frame(tiny_run):
    """The detector alone: each frame from an empty track state, the queries scoring >= the floor."""
    from vip3d.checkpoint import load_checkpoint
    from vip3d.data.dataset import scene_frames
    from vip3d.data.nuscenes_reader import NuScenesReader
    from vip3d.metrics.results_file import load_results
    from vip3d.predict import DETECTION_MIN_SCORE, DetectionPipeline, PredictRun, predict

    root, ckpt, tmp = tiny_run
    out = tmp / "detections.json"
    predict(PredictRun(ckpt, root, out, split="val", method="detections", progress=False))
    res = load_results(out)
    model, cfg = load_checkpoint(ckpt)
    reader = NuScenesReader(root)
    everything = DetectionPipeline(model, min_score=0.0)
    frames = list(scene_frames(reader, "val", cfg.data))
    for frame in frames:
        T = reader.sample(frame.sample_token[0]).T_global_ego
        with torch.no_grad():
            ref = model.forward_frame(frame, model.tracker.initial_state(1, "cpu"))
        got = res.samples[frame.sample_token[0]]
        assert len(got) == int((ref.detection_scores[0] >= DETECTION_MIN_SCORE).sum())
        assert (got.scores >= DETECTION_MIN_SCORE).all()
        # with no floor every newborn query is reported, and the same frame twice gives the same
        # boxes: nothing is carried from one frame to the next
        a = everything.step(frame, T)
        assert len(a) == cfg.model.head.num_newborn
        np.testing.assert_array_equal(a.translation, everything.step(frame, T).translation)
    # with HeadConfig.nms_radius_m the reported boxes are those its class-wise circle NMS keeps
    from dataclasses import replace

    from vip3d.model.boxes import circle_nms
    T = reader.sample(frames[0].sample_token[0]).T_global_ego
    full = everything.step(frames[0], T)
    model.cfg = replace(model.cfg, head=replace(model.cfg.head, nms_radius_m=3.0))
    kept = everything.step(frames[0], T)
    expect = circle_nms(torch.from_numpy(full.translation[:, :2]), torch.from_numpy(full.scores),
                        torch.from_numpy(full.labels), 3.0).numpy()
    assert 0 < len(kept) < len(full)
    np.testing.assert_allclose(kept.translation, full.translation[expect], atol=1e-6)


def test_predict_on_an_empty_split_is_one_line(tiny_run, tmp_path, capsys):
    from vip3d.cli import main

    _, ckpt, _ = tiny_run
    data = make_fake_nuscenes(tmp_path / "one", num_scenes=1, num_samples=3)
    out = tmp_path / "r.json"
    assert main(["predict", "--checkpoint", str(ckpt), "--data", str(data), "--out", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"vip3d predict: error: {data}: split 'val' has no samples (0 of its 1 scene(s) are in it), nothing to "
        "predict; choose another --split, or generate 2 or more scenes so that val gets one"]
    assert not out.exists()


def test_set_track_rule_changes_the_results_and_the_meta_records_it(tiny_run):
    from vip3d.cli import main
    from vip3d.data.nuscenes_reader import NuScenesReader

    root, ckpt, tmp = tiny_run
    runs = {}
    for name, extra in (("trained", []), ("strict", ["--set", "model.track_rules.birth_score=0.9"])):
        out = tmp / f"results_{name}.json"
        assert main(["predict", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(out), "--no-progress",
                     *extra]) == 0
        runs[name] = json.loads(out.read_text())
    first = NuScenesReader(root).scene("scene-0001").sample_tokens[0]
    # birth 0 reports every newborn query of the first frame; an untrained model's class scores stay far below 0.9
    assert len(runs["trained"]["results"][first]) == CPU_TINY.model.head.num_newborn
    assert len(runs["strict"]["results"][first]) < CPU_TINY.model.head.num_newborn
    count = {name: sum(len(recs) for recs in r["results"].values()) for name, r in runs.items()}
    assert count["strict"] < count["trained"]
    assert runs["strict"]["meta"]["track_rules_set"] == ["model.track_rules.birth_score=0.9"]
    assert "track_rules_set" not in runs["trained"]["meta"]


@pytest.mark.parametrize("item, message", [
    ("train.lr=1e-4", "--set 'train.lr=1e-4': only model.track_rules.* can change at inference (the rest is the "
                      "trained model's); e.g. --set model.track_rules.birth_score=0.5"),
    ("model.track_rules=1", "--set 'model.track_rules=1': only model.track_rules.* can change at inference"),
    ("model.track_rules.birth_score", "--set 'model.track_rules.birth_score': give KEY=VALUE"),
    ("model.track_rules.birth_score=2", "--set: model.track_rules: TrackRulesConfig: need 0 <= miss_score <= "
                                        "birth_score <= 1 and max_misses >= 1, got 0.0, 2.0, 5"),
    ("model.track_rules.miss_unsnapped=true", "--set: model.track_rules: TrackRulesConfig.miss_unsnapped needs "
                                              "snap_radius_m > 0"),
    ("model.track_rules.bogus=1", "--set: unknown config key 'model.track_rules.bogus'"),
])
def test_set_outside_the_track_rules_or_a_bad_value_is_one_line(tiny_run, tmp_path, capsys, item, message):
    from vip3d.cli import main

    root, ckpt, _ = tiny_run
    out = tmp_path / "r.json"
    assert main(["predict", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(out), "--no-progress",
                 "--set", item]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"vip3d predict: error: {message}"), err
    assert not out.exists()
