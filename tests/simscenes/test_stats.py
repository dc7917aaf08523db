"""The intent-readability classifiers on hand-built cases, from tracks and from tables on disk."""
import json

import numpy as np
import pytest

from simscenes.errors import UserError
from simscenes.stats import (AgentTrack, balanced_accuracy, cue_features, decision_index, intent_readability,
                             motion_features, tracks_from_dataset)


def _ped(scene, iid, intent, head_rel, n=8, decide=6):
    xy = np.array([[float(min(k, 3)), 0.0] for k in range(n)])  # walks 3 m east, then stands
    yaw = np.zeros(n)
    return AgentTrack(scene=scene, instance=str(iid), group="pedestrian", intent=intent, xy=xy, yaw=yaw,
                      left_lit=np.zeros(n, bool), right_lit=np.zeros(n, bool), brake=np.zeros(n, bool),
                      head_yaw=yaw + head_rel, ambiguous=np.arange(n) < decide)


def test_decision_index_and_features():
    tr = _ped("s", 1, "cross", 0.0)
    assert decision_index(tr) == 5  # last ambiguous keyframe, with 4 before it
    assert decision_index(_ped("s", 1, "cross", 0.0, decide=3)) is None  # not enough history
    assert decision_index(_ped("s", 1, "cross", 0.0, decide=8)) is None  # no decision inside the scene
    # an agent heading north (yaw pi/2) 1 m per keyframe: the past lies straight behind it
    tr = AgentTrack("s", "2", "vehicle_junction", "left", xy=np.array([[0.0, float(k)] for k in range(5)]),
                    yaw=np.full(5, np.pi / 2), left_lit=np.array([1, 0, 1, 1, 0], bool),
                    right_lit=np.zeros(5, bool), brake=np.array([0, 0, 0, 1, 1], bool),
                    head_yaw=np.full(5, np.nan), ambiguous=np.ones(5, bool))
    np.testing.assert_allclose(motion_features(tr, 4), [-4, 0, -3, 0, -2, 0, -1, 0, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(cue_features(tr, 4), [0.6, 0.0, 0.4])


def test_balanced_accuracy():
    assert balanced_accuracy(np.array([0, 0, 1, 1, 1, 1]), np.array([0, 1, 1, 1, 1, 1]), 2) == pytest.approx(0.75)


def test_cues_tell_what_motion_cannot():
    rng = np.random.default_rng(0)
    tracks = []
    for i in range(40):
        intent = "cross" if i % 2 == 0 else "wait"
        head = (0.0 if intent == "cross" else 1.3) + rng.uniform(-0.1, 0.1)
        tracks.append(_ped(f"scene-{i % 10}", i, intent, head))
    train = [f"scene-{i}" for i in range(7)]
    val = [f"scene-{i}" for i in range(7, 10)]
    res = intent_readability(tracks, train, val)["pedestrian"]
    assert res["n_train"] == 28 and res["n_val"] == 12 and res["val_class_counts"] == [4, 8]
    assert res["cue_accuracy"] == 1.0
    assert res["motion_accuracy"] == 0.5  # identical motion: one class predicted for all


def _write_dataset(root, head_by_scene):
    t = root / "v1.0-test"
    t.mkdir(parents=True)
    tables = {k: [] for k in ("scene", "log", "sample", "instance", "category", "sample_annotation")}
    cues, intents = [], []
    tables["category"].append({"token": "cat-ped", "name": "human.pedestrian.adult"})
    for si, (scene, heads) in enumerate(head_by_scene.items()):
        tables["log"].append({"token": f"log{si}", "location": "simtown-intersection-0"})
        tables["scene"].append({"token": f"sc{si}", "name": scene, "log_token": f"log{si}"})
        for k in range(8):
            tables["sample"].append({"token": f"s{si}-{k}", "scene_token": f"sc{si}", "timestamp": k * 500_000})
        for pi, (intent, head) in enumerate(heads):
            inst = f"i{si}-{pi}"
            tables["instance"].append({"token": inst, "category_token": "cat-ped"})
            intents.append({"instance_token": inst, "intent": intent})
            for k in range(8):
                tok = f"a{si}-{pi}-{k}"
                tables["sample_annotation"].append({"token": tok, "instance_token": inst, "sample_token": f"s{si}-{k}",
                                                    "translation": [min(k, 3), 0, 0.9], "rotation": [1, 0, 0, 0]})
                cues.append({"sample_annotation_token": tok, "turn_signal": "off", "indicator_lit": False,
                             "brake": False, "head_yaw": head, "ambiguous": k < 6, "intent": intent})
    for name, rows in tables.items():
        (t / f"{name}.json").write_text(json.dumps(rows))
    (t / "simscenes_cues.json").write_text(json.dumps(cues))
    (t / "simscenes_intents.json").write_text(json.dumps(intents))
    names = list(head_by_scene)
    (t / "simscenes_splits.json").write_text(json.dumps({"train": names[:-1], "val": names[-1:]}))


def test_reads_a_dataset_on_disk(tmp_path):
    scenes = {f"scene-{i}": [("cross", 0.05), ("wait", 1.3), ("wait", -1.25), ("cross", -0.02)] for i in range(4)}
    _write_dataset(tmp_path, scenes)
    tracks, splits = tracks_from_dataset(tmp_path)
    assert len(tracks) == 16 and splits["val"] == ["scene-3"]
    assert decision_index(tracks[0]) == 5
    res = intent_readability(tracks, splits["train"], splits["val"])["pedestrian"]
    assert (res["n_train"], res["n_val"], res["cue_accuracy"], res["motion_accuracy"]) == (12, 4, 1.0, 0.5)


def test_missing_tables_are_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no v1.0-"):
        tracks_from_dataset(tmp_path)
    (tmp_path / "v1.0-x").mkdir()
    with pytest.raises(UserError, match="scene.json: missing"):
        tracks_from_dataset(tmp_path)


@pytest.mark.parametrize("splits, message", [
    ({"train": ["scene-0"], "val": []}, "the val split is empty (1 train and 0 val scenes), nothing to score; "
                                        "generate 2 or more scenes"),
    ({"train": [], "val": ["scene-0"]}, "the train split is empty (0 train and 1 val scenes), nothing to fit the "
                                        "classifiers on; generate 2 or more scenes"),
])
def test_an_empty_split_is_one_line(tmp_path, capsys, splits, message):
    from simscenes.cli import main

    _write_dataset(tmp_path, {"scene-0": [("cross", 0.05), ("wait", 1.3)]})
    (tmp_path / "v1.0-test" / "simscenes_splits.json").write_text(json.dumps(splits))
    assert main(["stats", str(tmp_path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.splitlines() == [f"simscenes stats: error: {tmp_path}: {message}"]


def test_no_ambiguous_agent_in_val_is_one_line(tmp_path, capsys):
    from simscenes.cli import main

    _write_dataset(tmp_path, {"scene-0": [("cross", 0.05), ("wait", 1.3)], "scene-1": []})
    assert main(["stats", str(tmp_path)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"simscenes stats: error: {tmp_path}: no ambiguous agent in the val split (1 train and 1 val scenes), "
        "nothing to score; generate more or longer scenes"]
