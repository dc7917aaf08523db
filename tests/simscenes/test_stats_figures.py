"""The readability figures on simulated default scenes with cue noise 0: the full claim on 64 scenes
is slow (opt-in: --run-slow); CI runs 16 scenes, which can fail too.

Issue 3 asks for motion-only <= 65 % and cues >= 95 % (balanced accuracy on validation scenes).
"""
import dataclasses

import numpy as np
import pytest

from simscenes.config import DEFAULT
from simscenes.scene import simulate_scene, town_for_scene
from simscenes.stats import format_table, intent_readability, tracks_from_records


@pytest.mark.slow
def test_motion_vs_cue_readability():
    cfg = dataclasses.replace(DEFAULT, cue_noise=0.0)
    records = [simulate_scene(cfg, town_for_scene(cfg, 1, i), int(np.random.SeedSequence([1, i]).generate_state(1)[0]),
                              name=f"scene-{i:04d}") for i in range(64)]
    names = [r.name for r in records]
    val = names[::5]  # every 5th: cycles through the four town kinds
    res = intent_readability(tracks_from_records(records), [n for n in names if n not in val], val)
    print("\n" + format_table(res))
    for group, r in res.items():
        assert r["n_val"] >= 10, group
        assert r["motion_accuracy"] <= 0.65, (group, r)
        assert r["cue_accuracy"] >= 0.95, (group, r)


def test_motion_vs_cue_readability_reduced():
    """16 scenes (~12 s), the val scenes every 5th (all four towns): the cues read every group's intent
    (>= 95 %); motion stays <= 65 % on the groups with 15 or more val agents (lane changes, pedestrians;
    measured 0.34 / 0.59), the junction groups' 5 val agents are too few to hold it to a threshold."""
    cfg = dataclasses.replace(DEFAULT, cue_noise=0.0)
    records = [simulate_scene(cfg, town_for_scene(cfg, 1, i), int(np.random.SeedSequence([1, i]).generate_state(1)[0]),
                              name=f"scene-{i:04d}") for i in range(16)]
    names = [r.name for r in records]
    val = names[::5]
    res = intent_readability(tracks_from_records(records), [n for n in names if n not in val], val)
    assert all(r["n_val"] >= 5 for r in res.values()), {g: r["n_val"] for g, r in res.items()}
    for group, r in res.items():
        assert r["cue_accuracy"] >= 0.95, (group, r)
        if r["n_val"] >= 15:
            assert r["motion_accuracy"] <= 0.65, (group, r)
    assert sum(r["n_val"] >= 15 for r in res.values()) >= 2
