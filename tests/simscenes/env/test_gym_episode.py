"""An episode of the gymnasium environment written as a nuScenes-format scene: valid, and what the
policy saw (images, cue states) is what the dataset holds."""
from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import simscenes  # noqa: F401
from simscenes.errors import UserError
from simscenes.validate import validate_dataset
from simscenes.writer.config import WriterConfig
from simscenes.writer.scene_writer import encode_jpeg

STEPS = 4


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    env = gym.make("simscenes/TJunction-v0", render_mode="rgb_array",
                   config={"observation": {"camera_scale": 0.1}})
    obs, _ = env.reset(seed=12)
    observed = [obs["images"]]
    for _ in range(STEPS):
        obs, *_ = env.step(np.array([0.3, 0.0], np.float32))
        observed.append(obs["images"])
    root = tmp_path_factory.mktemp("episode") / "ds"
    counts = env.unwrapped.write_scene(root)
    return env, observed, root, counts


def test_written_episode_validates_clean(episode):
    env, _, root, counts = episode
    report = validate_dataset(root)
    assert report.problems == []
    assert counts["scene"] == 1 and counts["sample"] == STEPS + 1  # one keyframe per 0.5 s step, t = 0 included
    gen = json.loads((root / "v1.0-mini" / "simscenes_generator.json").read_text())
    assert gen["source"] == "simscenes.env episode" and gen["env_config"]["town"] == "tjunction"


def test_written_images_are_the_observed_images(episode):
    env, observed, root, _ = episode
    samples = json.loads((root / "v1.0-mini" / "sample_data.json").read_text())
    front = sorted((s for s in samples if "CAM_FRONT__" in s["filename"]), key=lambda s: s["timestamp"])
    assert len(front) == STEPS + 1
    q = WriterConfig().jpeg_quality
    for k, sd in enumerate(front):  # same pixels, same encoder settings -> same bytes
        assert (root / sd["filename"]).read_bytes() == encode_jpeg(observed[k][0], q)


def test_written_cue_states_are_the_observed_ones(episode):
    env, _, root, _ = episode
    cues = json.loads((root / "v1.0-mini" / "simscenes_cues.json").read_text())
    anns = {a["token"]: a for a in json.loads((root / "v1.0-mini" / "sample_annotation.json").read_text())}
    samples = {s["token"]: s["timestamp"] for s in json.loads((root / "v1.0-mini" / "sample.json").read_text())}
    seen = {(kf.timestamp_us, tuple(np.round(a.translation[:2], 4))): a.cue for kf in env.unwrapped.keyframes
            for a in kf.agents}
    assert cues
    for c in cues:
        ann = anns[c["sample_annotation_token"]]
        cue = seen[(samples[c["sample_token"]], tuple(np.round(ann["translation"][:2], 4)))]
        assert (c["turn_signal"], c["indicator_lit"], c["brake"], c["intent"], c["ambiguous"]) == \
            (cue.turn_signal.value, cue.indicator_lit, cue.brake, cue.intent, cue.ambiguous)


def test_writing_into_a_non_empty_folder_is_an_error_and_leaves_it_alone(episode, tmp_path):
    env = episode[0]
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(UserError, match="not an empty folder"):
        env.unwrapped.write_scene(tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize("frequency, steps", [(1, 2), (5, 10)])
def test_keyframes_are_at_2_hz_whatever_the_policy_frequency(frequency, steps):
    env = gym.make("simscenes/Arterial-v0", config={"observation": {"cameras": False}, "policy_frequency": frequency})
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.array([0.0, 0.0], np.float32))
    times = [kf.timestamp_us for kf in env.unwrapped.keyframes]
    assert len(times) == 5 and set(np.diff(times)) == {500_000}  # 2 s: t = 0, 0.5, ..., 2.0
