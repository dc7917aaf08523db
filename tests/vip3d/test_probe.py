"""`vip3d probe`: the probe fit and balanced accuracy, the label encodings, the per-frame extraction by
hand, and runs of the command on a tiny generated dataset (a few-step cpu-tiny checkpoint, and an
oracle detector whose queries are the labels)."""
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(1)  # shared 2-core machine

sys.path.insert(0, str(Path(__file__).resolve().parent))  # fake_nuscenes
from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.commands.probe import ProbeRun, run_probe  # noqa: E402
from vip3d.data.cues import indicator_class  # noqa: E402
from vip3d.data.ground_truth import GTAgent  # noqa: E402
from vip3d.errors import UserError  # noqa: E402
from vip3d.probe import (BANDS, BOX_FEATURES, TASKS, FrameBoxes, agent_labels,  # noqa: E402
                         balanced_accuracy, box_features, fit_probe, frame_samples, head_class, intent_task,
                         probe_task, watch_traffic_rad)

# ------------------------------------------------------------------------------ fitting and scoring

def test_balanced_accuracy_by_hand():
    y_true = np.array([0, 0, 0, 1, 1, 2])
    y_pred = np.array([0, 1, 0, 1, 1, 0])
    ba, recalls = balanced_accuracy(y_true, y_pred, 4)
    assert recalls == [pytest.approx(2 / 3), 1.0, 0.0, None]  # class 3 absent from y_true: not averaged
    assert ba == pytest.approx((2 / 3 + 1.0 + 0.0) / 3)


def _linear_case(n, rng):
    X = rng.normal(size=(n, 6))
    X[:, 5] = 7.0  # a constant feature (std 0) must not break the standardisation
    A = np.array([[2.0, -1.0, 0.0], [0.5, 1.5, -2.0], [0.0, 0.0, 1.0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])
    return X, np.argmax(X @ A + np.array([0.0, 0.3, -0.2]), axis=1)


def test_probe_reads_a_linear_label_and_is_deterministic():
    rng = np.random.default_rng(0)
    X, y = _linear_case(1500, rng)
    Xe, ye = _linear_case(1500, rng)
    probe = fit_probe(X, y, 3, l2=1e-3)
    ba, _ = balanced_accuracy(ye, probe.predict(Xe), 3)
    assert ba > 0.95
    again = fit_probe(X, y, 3, l2=1e-3)
    assert np.array_equal(probe.weight, again.weight) and np.array_equal(probe.bias, again.bias)


def test_probe_on_shuffled_labels_is_at_chance():
    # Eval labels independent of the features: each class's recall is a binomial share over ~1000
    # samples (std <= sqrt(0.25 / 1000) = 0.016), so balanced accuracy is 0.5 within 0.05 (> 3 std).
    rng = np.random.default_rng(1)
    X, Xe = rng.normal(size=(2000, 10)), rng.normal(size=(2000, 10))
    y, ye = rng.permutation(np.arange(2000) % 2), rng.permutation(np.arange(2000) % 2)
    res = probe_task({"f": X}, y, {"f": Xe}, ye, ("a", "b"))
    assert res["chance"] == 0.5 and res["skipped"] is None
    assert abs(res["f"]["balanced_accuracy"] - 0.5) < 0.05


def test_probe_task_counts_and_skips():
    X = np.arange(8, dtype=float)[:, None]
    res = probe_task({"q": X}, np.array([0, 0, 1, 1, 1, 2, 2, 2]), {"q": X[:3]}, np.array([0, 1, 1]),
                     ("a", "b", "c", "d"))
    assert (res["fit_n"], res["eval_n"]) == (8, 3)
    assert res["fit_counts"] == {"a": 2, "b": 3, "c": 3, "d": 0}
    assert res["eval_counts"] == {"a": 1, "b": 2, "c": 0, "d": 0}
    assert res["chance"] == 0.5 and set(res["q"]["recall"]) == {"a", "b", "c", "d"} and res["q"]["recall"]["c"] is None
    one = probe_task({"q": X}, np.zeros(8, dtype=int), {"q": X[:3]}, np.array([0, 1, 1]), ("a", "b"))
    assert one["skipped"] == "1 class(es) in fit, a probe needs 2" and one["q"] is None
    none = probe_task({"q": X}, np.array([0, 1] * 4), {"q": X[:0]}, np.zeros(0, dtype=int), ("a", "b"))
    assert none["skipped"] == "0 class(es) in eval, balanced accuracy needs 2" and none["chance"] is None


# ---------------------------------------------------------------------------------------- labels

def _cue(signal="off", lit=False, brake=False, head=None, intent="straight", ambiguous=False):
    return {"turn_signal": signal, "indicator_lit": lit, "brake": brake, "head_yaw": head, "intent": intent,
            "ambiguous": ambiguous}


def test_indicator_and_brake_labels():
    none, left, right, both = range(4)
    assert indicator_class(_cue()) == none
    assert indicator_class(_cue("left", True)) == left
    assert indicator_class(_cue("left", False)) == none  # switched on, dark phase of the blink
    assert indicator_class(_cue("right", True)) == right
    assert indicator_class(_cue("hazard", True)) == both
    assert indicator_class(_cue("hazard", False)) == none
    labels = agent_labels(0, "vehicle.car", _cue("right", True, brake=True), "straight", 0.0, "town-x", 1.3)
    assert labels == {"indicator": right, "brake": 1}  # not ambiguous: no intent task
    assert agent_labels(0, "vehicle.car", None, "left", 0.0, "town", 1.3) == {}  # no cue record


def test_head_labels_relative_to_the_body():
    ahead, left, right = range(3)
    assert head_class(_cue(head=0.5 + 0.1), 0.5, 1.3) == ahead
    assert head_class(_cue(head=0.5 + 1.3), 0.5, 1.3) == left  # counter-clockwise of the body
    assert head_class(_cue(head=0.5 - 1.3), 0.5, 1.3) == right
    assert head_class(_cue(head=0.5 + 0.64), 0.5, 1.3) == ahead and head_class(_cue(head=0.5 + 0.66), 0.5, 1.3) == left
    # across +-pi: body 3.0, head -3.0 is 0.283 rad to the left
    assert head_class(_cue(head=-3.0), 3.0, 1.3) == ahead and head_class(_cue(head=-3.0), 3.0, 0.4) == left
    assert head_class(_cue(head=None), 0.0, 1.3) is None
    assert agent_labels(1, "human.pedestrian.adult", _cue(head=None, intent="cross"), "cross", 0.0, "t", 1.3) == {}


def test_intent_labels_only_where_ambiguous():
    amb = dict(ambiguous=True)
    assert intent_task("vehicle.car", "left", "simtown-intersection-0") == "intent_vehicle_junction"
    assert intent_task("vehicle.car", "straight", "simtown-arterial-0") == "intent_vehicle_lane_change"
    assert intent_task("vehicle.car", "parked", "simtown-arterial-0") is None
    assert intent_task("human.pedestrian.adult", "wait", "x") == "intent_pedestrian"
    assert intent_task("movable_object.trafficcone", "static", "x") is None
    lab = agent_labels(0, "vehicle.car", _cue(**amb), "lane_change_left", 0.0, "simtown-arterial-0", 1.3)
    assert lab["intent_vehicle_lane_change"] == 0
    lab = agent_labels(0, "vehicle.car", _cue(**amb), "right", 0.0, "simtown-tjunction-0", 1.3)
    assert lab["intent_vehicle_junction"] == 2 and "intent_vehicle_lane_change" not in lab
    lab = agent_labels(0, "vehicle.car", _cue(intent="left"), None, 0.0, "simtown-tjunction-0", 1.3)
    assert "intent_vehicle_junction" not in lab  # not ambiguous (the record's intent is used without a record)
    lab = agent_labels(0, "vehicle.car", _cue(intent="left", **amb), None, 0.0, "simtown-tjunction-0", 1.3)
    assert lab["intent_vehicle_junction"] == 0
    lab = agent_labels(1, "human.pedestrian.adult", _cue(head=1.3, **amb), "wait", 0.0, "x", 1.3)
    assert lab == {"head": 1, "intent_pedestrian": 1}
    assert agent_labels(0, "vehicle.car", _cue(**amb), "parked", 0.0, "x", 1.3) == {"indicator": 0, "brake": 0}


def test_watch_traffic_angle_from_the_generator_config(tmp_path):
    assert watch_traffic_rad(tmp_path)[0] == 1.3  # assumed without the config: SimScenes' default
    (tmp_path / "simscenes_generator.json").write_text(json.dumps(
        {"config": {"world": {"cues": {"wait_head_yaw_rad": 1.1}}}}))
    assert watch_traffic_rad(tmp_path) == (1.1, str(tmp_path / "simscenes_generator.json"))


# ------------------------------------------------------------------------------------- extraction

def test_box_features_by_hand():
    T = np.eye(4)  # ego at (100, 200) heading north
    T[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]
    T[:2, 3] = [100.0, 200.0]
    box = np.array([10.0, 0.0, 0.8, 1.9, 4.5, 1.6, 0.0, 3.0, 4.0])  # 10 m ahead, along the ego
    past = np.array([[100.0, 208.0], [0.0, 0.0], [100.0, 206.0], [0.0, 0.0]])  # global
    f = box_features(box, past, np.array([True, False, True, False]), T)
    assert f.shape == (BOX_FEATURES,)
    np.testing.assert_allclose(f, [-2, 0, 1, 0, 0, 0, -4, 0, 1, 0, 0, 0, 0, 1, 1.9, 4.5, 1.6, 5.0], atol=1e-6)
    box[6] = math.pi / 2  # facing the ego's left: the point behind the ego is to the box's left
    f = box_features(box, past, np.array([True, False, False, False]), T)
    np.testing.assert_allclose(f[:6], [0, 2, 1, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(f[12:14], [1, 0], atol=1e-6)


def _agent(token, label, xy, cue, yaw=0.0, category=None):
    category = category or ("vehicle.car" if label == 0 else "human.pedestrian.adult")
    return GTAgent("s", f"ann-{token}", token, 0, label, category, (), np.array([*xy, 0.8]), np.ones(3),
                   np.array([1.0, 0, 0, 0]), yaw, np.zeros(2), np.zeros((1, 2)), np.zeros(1, bool), cue,
                   {"intent": cue["intent"] if cue else "straight"})


def _boxes(rows, labels, ids):
    rows = np.array([[x, y, 0.8, 1.9, 4.5, 1.6, 0.0, 0.0, 0.0] for x, y in rows])
    return FrameBoxes(rows, np.array(labels), np.arange(len(labels), dtype=np.float32)[:, None] * np.ones((1, 3)),
                      None if ids is None else np.array(ids))


@pytest.mark.parametrize("tracked", [True, False])
def test_frame_samples_match_label_and_keep_history(tracked):
    car = _agent("car", 0, (10.0, 0.0), _cue(brake=True))
    far = _agent("far", 0, (60.0, 0.0), _cue())
    ped = _agent("ped", 1, (5.0, 5.0), _cue(head=1.3, intent="wait", ambiguous=True), yaw=0.0)
    T0 = np.eye(4)
    # vehicle boxes: on the car, on the far car, on nothing; a pedestrian box on the car (other class)
    # and one 1.5 m from the pedestrian
    frame0 = _boxes([(10.5, 0.0), (60.0, 0.5), (30.0, 0.0), (10.0, 0.2), (5.0, 6.5)], [0, 0, 0, 1, 1],
                    [7, 8, 9, 10, 11] if tracked else None)
    history, counts = {}, {}
    out = frame_samples(frame0, "scene", 0, T0, [car, far, ped], "simtown-intersection-0", 1.3, history, counts)
    assert [(s.instance_token, s.agent_label) for s in out] == [("car", 0), ("ped", 1)]
    assert out[0].labels == {"indicator": 0, "brake": 1} and out[0].distance_m == pytest.approx(10.0)
    assert out[1].labels == {"head": 1, "intent_pedestrian": 1} and out[1].distance_m == pytest.approx(math.hypot(5, 5))
    np.testing.assert_array_equal(out[0].queries, [0, 0, 0])  # box 0's query
    np.testing.assert_array_equal(out[1].queries, [4, 4, 4])
    assert not out[0].box[2::3][:4].any()  # no history yet
    assert counts == {"vehicle": {"reported": 2, "gt": 1, "matched": 1, "samples": 1},
                      "pedestrian": {"reported": 2, "gt": 1, "matched": 1, "samples": 1}}
    # next keyframe: the ego moved 2 m along x, the car 2 m; the far car's box was kept in the history too
    T1 = np.eye(4)
    T1[0, 3] = 2.0
    car1 = _agent("car", 0, (12.0, 0.0), _cue())
    frame1 = _boxes([(10.0, 0.0)], [0], [7] if tracked else None)
    out = frame_samples(frame1, "scene", 1, T1, [car1], "simtown-intersection-0", 1.3, history, counts)
    assert len(out) == 1 and out[0].labels == {"indicator": 0, "brake": 0}
    np.testing.assert_allclose(out[0].box[:6], [-1.5, 0, 1, 0, 0, 0], atol=1e-6)  # from (10.5, 0) a keyframe ago
    keys = {("track", 7), ("track", 8), ("track", 9), ("track", 10), ("track", 11)} if tracked else \
        {("instance", "car"), ("instance", "far"), ("instance", "ped")}
    assert set(history) == keys


# --------------------------------------------------------------------------------- the command

@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A 4-scene, 12-keyframe `mini` SimScenes dataset (3 train, 1 val) and a 2-step cpu-tiny checkpoint
    that reports every query (birth and miss score 0), so some boxes land on agents."""
    from vip3d.cli import main

    exe = Path(sys.executable).with_name("simscenes")
    if not exe.exists() and shutil.which("simscenes") is None:
        pytest.skip("simscenes CLI not installed")
    tmp = tmp_path_factory.mktemp("probe")
    root = tmp / "ds"
    subprocess.run([str(exe) if exe.exists() else "simscenes", "generate", "--out", str(root), "--scenes", "4",
                    "--preset", "mini", "--seed", "5", "--keyframes", "12", "--no-progress"],
                   check=True, capture_output=True, timeout=300)
    (tmp / "all.json").write_text(json.dumps({"model": {"track_rules": {"birth_score": 0.0, "miss_score": 0.0,
                                                                    "miss_unsnapped": False}}}))
    assert main(["train", "--data", str(root), "--preset", "cpu-tiny", "--config", str(tmp / "all.json"),
                 "--out", str(tmp / "run"), "--max-steps", "2"]) == 0
    return root, tmp / "run" / "checkpoint.pt", tmp


def _check_structure(report):
    assert set(report) == {"meta", "matching", "tasks"}
    assert set(report["tasks"]) == set(TASKS)
    for name, task in report["tasks"].items():
        assert task["classes"] == list(TASKS[name].classes)
        assert list(task["bands"]) == [b for b, _, _ in BANDS]
        for band, r in task["bands"].items():
            assert sum(r["fit_counts"].values()) == r["fit_n"] and sum(r["eval_counts"].values()) == r["eval_n"]
            assert (r["skipped"] is None) == (r["queries"] is not None) == (r["box"] is not None)
        for key in ("fit_n", "eval_n"):
            assert sum(task["bands"][b][key] for b, _, _ in BANDS[:3]) == task["bands"]["all"][key]
            assert sum(task["bands"][b][key] for b, _, _ in BANDS[:2]) == task["bands"]["0-30"][key]


def test_probe_command_on_tracks(generated, capsys):
    from vip3d.checkpoint import load_checkpoint
    from vip3d.cli import main
    from vip3d.data.dataset import scene_frames
    from vip3d.data.ground_truth import GroundTruth
    from vip3d.inference import StreamingInference
    from vip3d.metrics.epa import match_agents

    root, ckpt, tmp = generated
    out = tmp / "probe.json"
    assert main(["probe", "--checkpoint", str(ckpt), "--data", str(root), "--out", str(out), "--no-progress"]) == 0
    assert "balanced accuracy" in capsys.readouterr().out
    report = json.loads(out.read_text())
    _check_structure(report)
    m = report["meta"]
    assert (m["source"], m["split_fit"], m["split_eval"], len(m["scenes_fit"]), len(m["scenes_eval"])) == \
        ("tracks", "train", "val", 3, 1)
    assert m["watch_traffic_rad"] == 1.3 and m["feature_dims"]["box"] == BOX_FEATURES
    # counts: every matched vehicle has an indicator and a brake label, every pedestrian a head yaw
    for role in ("fit", "eval"):
        veh, ped = report["matching"][role]["vehicle"], report["matching"][role]["pedestrian"]
        assert report["tasks"]["brake"]["bands"]["all"][f"{role}_n"] == veh["samples"] == veh["matched"]
        assert report["tasks"]["indicator"]["bands"]["all"][f"{role}_n"] == veh["samples"]
        assert report["tasks"]["head"]["bands"]["all"][f"{role}_n"] == ped["samples"]
    # the matched agents, recounted by running the stream by hand (it resets itself at scene changes)
    model, cfg = load_checkpoint(ckpt)
    gt, stream = GroundTruth(root), StreamingInference(model, cfg)
    for role, split in (("fit", "train"), ("eval", "val")):
        matched, total = [0, 0], [0, 0]
        for frame in scene_frames(root, split, cfg.data):
            pred = stream.step(frame)
            T = gt.reader.sample(frame.sample_token[0]).T_global_ego
            xy = (pred.boxes[:, :3].double().numpy() @ T[:3, :3].T + T[:3, 3])[:, :2]
            for label in (0, 1):
                agents = [a for a in gt.agents(frame.sample_token[0]) if a.label == label]
                gxy = np.array([a.translation[:2] for a in agents]).reshape(-1, 2)
                near = np.linalg.norm(gxy - T[:2, 3], axis=1) < 50.0
                hit = match_agents(xy[pred.labels.numpy() == label], gxy, 2.0) >= 0
                matched[label] += int((hit & near).sum())
                total[label] += int(near.sum())
        got = report["matching"][role]
        assert [got["vehicle"]["matched"], got["pedestrian"]["matched"]] == matched
        assert [got["vehicle"]["gt"], got["pedestrian"]["gt"]] == total


def test_probe_on_an_oracle_detector_reads_every_label(generated, monkeypatch):
    """Detections source with a detector that reports every GT agent, its labels one-hot as its query:
    every probe that is not skipped reads its label perfectly, and the counts are the GT agents'."""
    import vip3d.commands.probe as command
    from vip3d.data.ground_truth import GroundTruth
    from vip3d.inference import FramePrediction

    root, ckpt, tmp = generated
    root = Path(shutil.copytree(root, tmp / "ds_ab"))  # two scenes a side (named splits): more classes in eval
    splits = root / "v1.0-mini" / "simscenes_splits.json"
    splits.write_text(json.dumps({**json.loads(splits.read_text()), "a": ["scene-0000", "scene-0002"],
                                  "b": ["scene-0001", "scene-0003"]}))
    gt = GroundTruth(root)
    watch = watch_traffic_rad(gt.reader.meta_dir)[0]
    slots = {name: sum(len(TASKS[n].classes) for n in list(TASKS)[:i]) for i, name in enumerate(TASKS)}

    def oracle(model, frame, min_score):
        info = gt.reader.sample(frame.sample_token[0])
        T_inv = np.linalg.inv(info.T_global_ego)
        boxes, labels, queries = [], [], []
        for a in gt.agents(info.token):
            xyz = T_inv[:3, :3] @ a.translation + T_inv[:3, 3]
            yaw = a.yaw - math.atan2(info.T_global_ego[1, 0], info.T_global_ego[0, 0])
            boxes.append([*xyz, *a.size_wlh, yaw, 0.0, 0.0])
            labels.append(a.label)
            q = np.zeros(sum(len(t.classes) for t in TASKS.values()))
            for name, c in agent_labels(a.label, a.category, a.cue, a.intent["intent"], a.yaw, info.location,
                                        watch).items():
                q[slots[name] + c] = 1.0
            queries.append(q)
        n = len(labels)
        return FramePrediction(torch.tensor(np.array(boxes).reshape(n, 9)), torch.ones(n), torch.tensor(labels),
                               torch.arange(n), torch.zeros(n, 0), torch.zeros(n, 0),
                               torch.tensor(np.array(queries).reshape(n, -1), dtype=torch.float32))

    monkeypatch.setattr(command, "detect", oracle)
    report = run_probe(ProbeRun(ckpt, root, tmp / "oracle.json", source="detections", split_fit="a", split_eval="b",
                                progress=False))
    assert (report["meta"]["scenes_fit"], report["meta"]["scenes_eval"]) == (["scene-0000", "scene-0002"],
                                                                             ["scene-0001", "scene-0003"])
    _check_structure(report)
    assert json.loads((tmp / "oracle.json").read_text())["tasks"] == report["tasks"]
    for role in ("fit", "eval"):
        for c in ("vehicle", "pedestrian"):
            r = report["matching"][role][c]
            assert r["gt"] == r["matched"] == r["samples"] == r["reported"] > 0
    read = 0
    for name, task in report["tasks"].items():
        for band, r in task["bands"].items():
            if r["skipped"] is None:  # a class never seen in fit cannot be predicted; all others are
                assert all(r["queries"]["recall"][c] == 1.0 for c, n in r["eval_counts"].items()
                           if n and r["fit_counts"][c]), (name, band)
                read += 1
    assert read >= 4  # some probes were fitted (brake and head at least, in 'all')
    assert report["tasks"]["brake"]["bands"]["all"]["skipped"] is None


def test_probe_errors_are_one_line(generated, tmp_path, capsys):
    from vip3d.cli import main

    root, ckpt, _ = generated
    base = ["probe", "--out", str(tmp_path / "p.json"), "--no-progress"]
    assert main(base + ["--checkpoint", str(tmp_path / "none.pt"), "--data", str(root)]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    plain = make_fake_nuscenes(tmp_path / "plain", num_scenes=2, num_samples=3, cues=False)
    assert main(base + ["--checkpoint", str(ckpt), "--data", str(plain)]) == 2
    assert "no cue tables, probes need a SimScenes dataset" in capsys.readouterr().err
    assert main(base + ["--checkpoint", str(ckpt), "--data", str(root), "--split-eval", "test"]) == 2
    assert "unknown split 'test'" in capsys.readouterr().err
    assert main(base + ["--checkpoint", str(ckpt), "--data", str(root), "--split-eval", "train"]) == 2
    assert "share scene" in capsys.readouterr().err
    # a perception-stage detector: its queries through --source detections only
    assert main(["train", "--data", str(root), "--preset", "cpu-tiny", "--stage", "perception",
                 "--out", str(tmp_path / "perception"), "--max-steps", "1"]) == 0
    perception = ["--checkpoint", str(tmp_path / "perception" / "checkpoint.pt"), "--data", str(root)]
    assert main(base + perception) == 2
    assert "perception-stage detector has no trained tracker" in capsys.readouterr().err
    assert main(base + perception + ["--source", "detections", "--min-score", "0", "--max-scenes", "1"]) == 0
    _check_structure(json.loads((tmp_path / "p.json").read_text()))
    (tmp_path / "p.json").unlink()
    with pytest.raises(UserError, match="unknown --source"):
        ProbeRun(ckpt, root, source="lidar")
    assert not (tmp_path / "p.json").exists()
