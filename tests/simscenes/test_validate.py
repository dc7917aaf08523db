"""`simscenes validate` on a clean dataset and on corrupted copies: one line per problem, no traceback."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from simscenes.cli import main
from simscenes.validate import validate_dataset
from test_writer_fakes import write_fake_dataset

VERSION = "v1.0-test"
TD = Path(VERSION)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = tmp_path_factory.mktemp("clean_ds")
    write_fake_dataset(root, VERSION)
    return root


@pytest.fixture
def copy(clean, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(clean, dst)
    return dst


def _table(root, name):
    return json.loads((root / VERSION / f"{name}.json").read_text())


def _put(root, name, records):
    (root / VERSION / f"{name}.json").write_text(json.dumps(records))  # allow_nan: bare NaN tokens


def test_clean_dataset_is_valid(clean, capsys):
    assert validate_dataset(clean).problems == []
    assert main(["validate", str(clean)]) == 0
    assert "OK (1 scene, 4 sample, 12 sample_annotation, 28 sample_data)" in capsys.readouterr().out


def test_truncated_json(copy):
    path = copy / VERSION / "sample_annotation.json"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    problems = validate_dataset(copy).problems
    assert problems[0].startswith("v1.0-test/sample_annotation.json: not valid JSON (")
    # Annotations are gone, so every instance's first/last token dangles: reported, not raised.
    assert all("Traceback" not in p for p in problems)


def test_missing_jpeg(copy):
    sd = next(s for s in _table(copy, "sample_data") if s["fileformat"] == "jpg")
    (copy / sd["filename"]).unlink()
    assert validate_dataset(copy).problems == [
        f"v1.0-test/sample_data.json: record {sd['token']}: file {sd['filename']} is missing"]


def test_dangling_token(copy):
    anns = _table(copy, "sample_annotation")
    anns[0]["visibility_token"] = "7"
    anns[1]["instance_token"] = "0" * 32
    _put(copy, "sample_annotation", anns)
    problems = validate_dataset(copy).problems
    assert f"v1.0-test/sample_annotation.json: record {anns[0]['token']}: visibility_token 7 points to no visibility record" in problems
    assert f"v1.0-test/sample_annotation.json: record {anns[1]['token']}: instance_token {'0' * 32} points to no instance record" in problems


def test_nan_translation(copy):
    poses = _table(copy, "ego_pose")
    poses[3]["translation"][1] = float("nan")
    _put(copy, "ego_pose", poses)
    assert "NaN" in (copy / VERSION / "ego_pose.json").read_text()
    assert validate_dataset(copy).problems == [
        f"v1.0-test/ego_pose.json: record {poses[3]['token']}: translation [1] is nan"]


def test_wrong_image_size(copy):
    sd = next(s for s in _table(copy, "sample_data") if s["fileformat"] == "jpg")
    Image.new("RGB", (100, 50)).save(copy / sd["filename"], format="JPEG")
    assert validate_dataset(copy).problems == [
        f"v1.0-test/sample_data.json: record {sd['token']}: image {sd['filename']} is 100x50, record says 160x90"]


def test_broken_chain_bad_quaternion_bad_cloud_missing_map(copy):
    samples = _table(copy, "sample")
    samples[1]["prev"] = samples[2]["token"]
    _put(copy, "sample", samples)
    anns = _table(copy, "sample_annotation")
    anns[0]["rotation"] = [1.0, 0.0, 0.0, 0.5]
    anns[2]["size"] = [1.0, 0.0, 1.0]
    _put(copy, "sample_annotation", anns)
    sd = next(s for s in _table(copy, "sample_data") if s["fileformat"] == "pcd")
    with open(copy / sd["filename"], "ab") as f:
        f.write(b"\0\0\0")
    (copy / "maps" / "expansion" / "town-test.json").unlink()
    problems = validate_dataset(copy).problems
    fn = "v1.0-test/sample.json"
    assert f"{fn}: record {samples[0]['token']}: next is {samples[1]['token']} but its prev is {samples[2]['token']}" in problems
    assert f"v1.0-test/sample_annotation.json: record {anns[0]['token']}: rotation is not a unit quaternion (norm 1.118034)" in problems
    assert f"v1.0-test/sample_annotation.json: record {anns[2]['token']}: size [1.0, 0.0, 1.0] is not positive" in problems
    assert any(p.startswith(f"v1.0-test/sample_data.json: record {sd['token']}: point cloud") and "not a multiple of 20" in p
               for p in problems)
    assert "maps/expansion/town-test.json: map of location 'town-test' is missing" in problems


def test_cli_exit_code_and_no_traceback(copy):
    (copy / VERSION / "scene.json").write_text('[{"token": ')
    proc = subprocess.run([sys.executable, "-m", "simscenes.cli", "validate", str(copy)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stdout + proc.stderr
    assert proc.stdout.splitlines()[0].startswith("v1.0-test/scene.json: not valid JSON (")
    assert main(["validate", str(copy / "nowhere")]) == 1
