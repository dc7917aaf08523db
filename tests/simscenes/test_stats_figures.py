"""Slow (opt-in: --run-slow): the readability figures on simulated default scenes with cue noise 0.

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
