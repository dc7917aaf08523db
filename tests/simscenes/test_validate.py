"""`simscenes validate` on a clean dataset and on corrupted copies: one line per problem, no traceback."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image
from test_writer_fakes import write_fake_dataset

from simscenes.cli import main
from simscenes.validate import validate_dataset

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



@pytest.mark.parametrize("where, message", [
    ("nowhere", "{p}: no such folder; give a dataset root (it holds v1.0-*/, samples/, maps/)"),
    ("a_file", "{p} is a file; give a dataset root folder (it holds v1.0-*/, samples/, maps/)"),
    ("empty", "{p}: no v1.0-* table folder"),
])
def test_validate_on_no_dataset_is_one_line_and_exit_2(tmp_path, capsys, where, message):
    path = tmp_path / where
    if where == "a_file":
        path.write_text("x")
    elif where == "empty":
        path.mkdir()
    assert main(["validate", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.splitlines() == [f"simscenes validate: error: {message.format(p=path)}"]


# values a careless or hostile edit puts into a field: a string number, a list inside a list, an
# object, null, a float / bool / negative for an int, an empty list, a list nested 300 deep
NESTED = [[[[]]]]
for _ in range(300):
    NESTED = [NESTED]
BAD_VALUES = ["1545000000", "abc", [["x"]], {"a": 1}, None, 1.5, True, -1, [], NESTED]


@pytest.mark.parametrize("bad", BAD_VALUES, ids=lambda v: type(v).__name__ + ("-deep" if v is NESTED else ""))
def test_a_wrongly_typed_field_anywhere_is_a_problem_line_not_a_crash(copy, bad):
    """Every schema field of one record of every table at once: each wrongly typed field is named on a
    line of its own, and the checker never stops early."""
    from simscenes.validate import SCHEMA, _Checker

    expected = []
    for table, keys in SCHEMA.items():
        path = copy / VERSION / f"{table}.json"
        if not path.exists():
            continue
        records = json.loads(path.read_text())
        for key, kind in keys.items():
            if not _Checker._type_ok(bad, kind):
                records[min(1, len(records) - 1)][key] = bad
                expected.append((table, key))
        path.write_text(json.dumps(records))
    assert len(expected) > 30
    problems = validate_dataset(copy).problems
    assert not any("stopped early" in p or "Traceback" in p for p in problems)
    assert all(len(p) < 400 and "\n" not in p for p in problems)
    for table, key in expected:
        assert any(p.startswith(f"{VERSION}/{table}.json: record ") and f": {key} " in p for p in problems), (table, key)


def test_string_timestamp_and_list_in_attribute_tokens_are_one_line_each(copy):
    samples = _table(copy, "sample")
    samples[2]["timestamp"] = str(samples[2]["timestamp"])
    _put(copy, "sample", samples)
    anns = _table(copy, "sample_annotation")
    anns[0]["attribute_tokens"] = [anns[0]["attribute_tokens"]]
    _put(copy, "sample_annotation", anns)
    problems = validate_dataset(copy).problems
    assert problems == [
        f"v1.0-test/sample.json: record {samples[2]['token']}: timestamp must be int, got '{samples[2]['timestamp']}'",
        f"v1.0-test/sample_annotation.json: record {anns[0]['token']}: attribute_tokens must be a list of strings "
        f"(tokens), got {anns[0]['attribute_tokens']}"]


def test_absurdly_nested_json_is_one_line(copy):
    (copy / VERSION / "attribute.json").write_text("[" * 100_000 + "]" * 100_000)
    (copy / "maps" / "expansion" / "town-test.json").write_text('{"a": ' * 50_000 + "1" + "}" * 50_000)
    problems = validate_dataset(copy).problems
    assert "v1.0-test/attribute.json: JSON nested too deeply to parse (no nuScenes table nests past 3 levels)" in problems
    assert "maps/expansion/town-test.json: JSON nested too deeply to parse" in problems
    assert not any("stopped early" in p for p in problems)


def test_a_png_under_a_jpg_name(copy):
    sd = next(s for s in _table(copy, "sample_data") if s["fileformat"] == "jpg")
    Image.new("RGB", (sd["width"], sd["height"])).save(copy / sd["filename"], format="PNG")
    assert validate_dataset(copy).problems == [
        f"v1.0-test/sample_data.json: record {sd['token']}: image {sd['filename']} holds a PNG image, "
        "its fileformat says jpg (JPEG)"]


def test_empty_and_cut_short_point_clouds(copy):
    """0 bytes is always a problem; a cloud cut at a point boundary is caught against the size
    simscenes generate wrote in the scene's finished mark."""
    clouds = [s for s in _table(copy, "sample_data") if s["fileformat"] == "pcd"]
    full = (copy / clouds[1]["filename"]).stat().st_size
    assert full % 20 == 0 and full >= 40
    mark = copy / ".simscenes" / "scenes" / "scene-0000.json"
    mark.parent.mkdir(parents=True)
    mark.write_text(json.dumps({"files": {clouds[1]["filename"]: full}}))
    (copy / clouds[0]["filename"]).write_bytes(b"")
    with open(copy / clouds[1]["filename"], "r+b") as f:
        f.truncate(full // 20 // 2 * 20)
    assert validate_dataset(copy).problems == [
        f"v1.0-test/sample_data.json: record {clouds[0]['token']}: point cloud {clouds[0]['filename']} is empty "
        "(0 bytes, no points)",
        f"v1.0-test/sample_data.json: record {clouds[1]['token']}: file {clouds[1]['filename']} is cut short or "
        f"changed: {full // 20 // 2} points ({full // 20 // 2 * 20} bytes), the generator wrote {full // 20} ({full} bytes)"]


@pytest.mark.parametrize("origin", [["a", 0.0], [1.0], None, [float("nan"), 0.0]])
def test_a_bad_map_mask_origin(copy, origin):
    maps = _table(copy, "map")
    assert maps[0]["simscenes_mask_origin_m"] == [-60.0, -60.0]  # the stub map has no surface: about the origin
    maps[0]["simscenes_mask_origin_m"] = origin
    _put(copy, "map", maps)
    problems = validate_dataset(copy).problems
    assert problems == [f"{TD / 'map.json'}: record {maps[0]['token']}: simscenes_mask_origin_m {origin!r} is not "
                        "[x, y] in finite metres"]
