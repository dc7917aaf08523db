"""An episode written out as a one-scene nuScenes-format dataset, through `simscenes generate`'s writer.

The episode's 2 Hz keyframes (ego poses, agents and the cue states the policy saw) form a
SceneRecord; `simscenes.generate.render_and_stage` renders and writes it exactly as a generated
scene (JPEGs, LIDAR_TOP cloud, tables, the town's HD map), then the tables are assembled. The
images are re-rendered at the observation's camera scale, so they equal the observed ones.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from simscenes.errors import UserError
from simscenes.generate import (GENERATOR_VERSION, STATE_DIR, GenerateConfig, _commit, config_record,
                                render_and_stage)
from simscenes.writer.dataset import assemble_dataset


def write_episode(env, out_dir, name: str = "scene-0000") -> dict:
    """Write `env`'s episode so far under `out_dir` (which must be new or empty); returns table counts."""
    if env.world is None or not env.keyframes:
        raise UserError("no episode to write: call reset() first")
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"{out} is not an empty folder; give a new or empty one for the episode")
    cfg = env.config
    wcfg = dataclasses.replace(env.world_cfg, num_keyframes=len(env.keyframes))
    gen = GenerateConfig(out_dir=out, scenes=1, seed=env.scene_seed, preset=cfg["preset"], hide_cues=cfg["hide_cues"],
                         rig_scale=cfg["observation"]["camera_scale"], cue_scale=cfg["cue_scale"],
                         world_overrides=(("num_keyframes", wcfg.num_keyframes),), progress=False)
    record = env.scene_record(name)
    staging = out / STATE_DIR / "staging" / name
    staging.mkdir(parents=True)
    try:
        timings = render_and_stage(gen, record, env.town, name, f"{env.town.name}, gymnasium episode, seed "
                                   f"{env.scene_seed}", staging)
        _commit(staging, out, name, timings["parts_bytes"])
    except BaseException:
        shutil.rmtree(out / STATE_DIR, ignore_errors=True)
        raise
    parts = json.loads((out / STATE_DIR / "scenes" / f"{name}.json").read_text())
    generator = {"version": GENERATOR_VERSION, "dataset_version": gen.version_dir, "preset": gen.preset,
                 "seed": gen.seed, "hide_cues": gen.hide_cues, "scenes": 1, "config": config_record(gen),
                 "source": "simscenes.env episode", "env_config": cfg}
    counts = assemble_dataset(out, gen.version_dir, [parts], generator, gen.writer, gen.seed)
    shutil.rmtree(out / STATE_DIR / "staging", ignore_errors=True)
    return counts
