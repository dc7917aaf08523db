"""Past one machine: `generate --shard I/N` + `merge`, and `generate --executor ray`, against one
sequential run, byte for byte."""
from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import pytest

from simscenes.cli import main
from simscenes.generate import GenerateConfig, generate_dataset, keyframe_override
from simscenes.merge import merge_shards
from simscenes.validate import validate_dataset

SCENES, KEYFRAMES, SEED, SCALE = 2, 2, 11, 0.25


def _config(out: Path, **kw) -> GenerateConfig:
    return GenerateConfig(out_dir=out, scenes=SCENES, seed=SEED, preset="mini", rig_scale=SCALE,
                          world_overrides=keyframe_override("mini", KEYFRAMES), progress=False, **kw)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    root = tmp_path_factory.mktemp("single") / "ds"
    generate_dataset(_config(root))
    return root


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    base = tmp_path_factory.mktemp("shards")
    parts = [base / "part0", base / "part1"]
    for i, part in enumerate(parts):
        generate_dataset(_config(part, shard=(i, 2)))
    return parts


def test_shards_hold_disjoint_scenes_and_no_tables(shards):
    names = [sorted(p.stem for p in (part / ".simscenes" / "scenes").glob("*.json")) for part in shards]
    assert names == [["scene-0000"], ["scene-0001"]]
    assert not any((part / "v1.0-mini").exists() for part in shards)
    assert json.loads((shards[1] / ".simscenes" / "manifest.json").read_text())["shard"] == \
        {"index": 1, "count": 2, "scenes": 2}


def test_merged_shards_equal_one_run_byte_for_byte(single, shards, tmp_path):
    out = tmp_path / "merged"
    counts = merge_shards(out, list(reversed(shards)))  # the order of the parts does not matter
    assert counts["scene"] == SCENES
    assert _tree(out) == _tree(single)
    assert validate_dataset(out).problems == []


@pytest.mark.parametrize("case", ["overlap", "missing", "whole", "scenes"])
def test_mismatched_parts_are_one_line_and_write_nothing(single, shards, tmp_path, capsys, case):
    parts = {"overlap": [shards[0], shards[0]], "missing": [shards[0]], "whole": [shards[0], single]}.get(case)
    if case == "scenes":  # a part of a 3-scene dataset beside a part of a 2-scene one
        other = tmp_path / "other"
        shutil.copytree(shards[1], other)
        manifest = other / ".simscenes" / "manifest.json"
        record = json.loads(manifest.read_text())
        record["shard"]["scenes"] = 3
        manifest.write_text(json.dumps(record))
        parts = [shards[0], other]
    out = tmp_path / "merged"
    rc = main(["merge", str(out), *map(str, parts)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert {"overlap": "overlapping", "missing": "1/2 missing", "whole": "whole dataset",
            "scenes": "of 3 scenes"}[case] in err
    assert not out.exists()


def test_a_folder_keeps_its_shard(shards, capsys):
    rc = main(["generate", "--out", str(shards[0]), "--scenes", str(SCENES), "--seed", str(SEED),
               "--keyframes", str(KEYFRAMES), "--shard", "1/2", "--no-progress"])
    assert rc == 2 and "holds shard 0/2" in capsys.readouterr().err


def test_executor_ray_without_ray_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as when it is not installed
    out = tmp_path / "ds"
    rc = main(["generate", "--out", str(out), "--scenes", "1", "--executor", "ray", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "pip install .[distributed]" in err
    assert not out.exists()


def test_ray_tasks_give_the_sequential_bytes(single, tmp_path, ray_local):
    summary = generate_dataset(_config(tmp_path / "ray", executor="ray"))
    assert _tree(tmp_path / "ray") == _tree(single)
    assert summary["generated"] == [0, 1]
    timings = summary["timings"].values()
    assert all(t["pid"] != os.getpid() for t in timings)  # made in Ray's workers
    assert sum(t["renderer_built"] for t in timings) == len({t["pid"] for t in timings})  # one per process
