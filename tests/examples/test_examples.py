"""The examples: a scripted episode logged to rerun, and ViP3D run online on the environment."""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import simscenes  # noqa: F401

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "vip3d" / "viz"))  # shared viz test helpers

from rrd_reading import counts, entity_rows, verify  # noqa: E402


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_scripted_episode_is_logged_to_a_rerun_recording(tmp_path, capsys):
    ex = _example("scripted_rerun")
    rrd, ds = tmp_path / "ep.rrd", tmp_path / "ds"
    assert ex.main(["--town", "TJunction", "--steps", "3", "--camera-scale", "0.1", "-o", str(rrd),
                    "--dataset", str(ds)]) == 0
    assert f"rerun {rrd}" in capsys.readouterr().out
    assert verify(rrd).returncode == 0
    rows = entity_rows(rrd)
    anns = json.loads((ds / "v1.0-mini" / "sample_annotation.json").read_text())
    samples = sorted(json.loads((ds / "v1.0-mini" / "sample.json").read_text()), key=lambda s: s["timestamp"])
    per_sample = [sum(a["sample_token"] == s["token"] for a in anns) for s in samples]
    assert len(samples) == 4 and counts(rows, "/world/gt/boxes", "Boxes3D:centers") == per_sample
    summary = rows["/summary"]["TextDocument:text"][0]
    assert "| 3 | 1.5 |" in str(summary)  # the third step's row in the reward table


def test_bad_steps_is_one_line_and_exit_2(capsys):
    assert _example("scripted_rerun").main(["--steps", "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_scoring_perfect_predictions_gives_epa_one_and_zero_error():
    ex = _example("vip3d_online")
    env = gym.make("simscenes/Intersection-v0", config={"observation": {"cameras": False}})
    obs, _ = env.reset(seed=3)
    for _ in range(14):
        obs, *_ = env.step(np.array([0.0, 0.0], np.float32))
    kfs = env.unwrapped.keyframes
    T = 12
    preds = []
    for k, kf in enumerate(kfs):  # the truth as the prediction, 6 identical modes, for every agent in range
        T_ego = np.linalg.inv(kf.T_global_ego)
        agents = [a for a in kf.agents if ex.class_index(a.category) is not None
                  and np.abs(T_ego[:2, :2] @ a.translation[:2] + T_ego[:2, 3]).max() <= 51.2]
        fut = np.zeros((len(agents), 6, T, 2))
        for i, a in enumerate(agents):
            for j in range(T):
                after = kfs[k + 1 + j].agents if k + 1 + j < len(kfs) else []
                later = [b for b in after if b.instance_id == a.instance_id]
                fut[i, :, j] = later[0].translation[:2] if later else a.translation[:2]
        labels = np.array([ex.class_index(a.category) for a in agents], dtype=np.int64)
        preds.append((labels, np.array([a.translation[:2] for a in agents]).reshape(-1, 2), fut))
    counts_ = ex.score(kfs, preds, T, 51.2)
    vehicles = counts_["vehicle"]
    assert vehicles.num_gt > 0  # frames 0..2 have a full 12-step future (15 keyframes)
    assert vehicles.epa() == 1.0 and vehicles.num_fp == 0
    assert vehicles.min_ade == 0.0 and vehicles.min_fde == 0.0


def test_vip3d_runs_online_on_the_camera_observations(tmp_path):
    ex = _example("vip3d_online")
    out = tmp_path / "score.json"
    assert ex.main(["--steps", "2", "--out", str(out)]) == 0  # the shipped perception weights
    result = json.loads(out.read_text())
    assert result["frames"] == 3 and result["town"] == "simtown-intersection-0"
    assert set(result["per_class"]) == {"vehicle", "pedestrian"}
    vehicles = result["per_class"]["vehicle"]
    assert vehicles["predicted"] == round(result["predicted_per_frame"] * 3) - result["per_class"]["pedestrian"]["predicted"]
    # the shipped detector finds the cars where they are: images, intrinsics and ego frame line up
    assert vehicles["predicted"] >= 3 and vehicles["false_positives"] <= vehicles["predicted"] // 2
