"""`simscenes view`: a ground-truth-only recording of one scene (on the fake nuScenes-layout dataset)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "vip3d" / "viz"))  # shared viz test helpers

from rrd_reading import counts, entity_rows, verify  # noqa: E402
from viz_fixtures import fake_dataset  # noqa: E402

from simscenes.cli import main  # noqa: E402


def test_view_writes_ground_truth_recording(tmp_path, capsys):
    root = fake_dataset(tmp_path / "ds")
    rrd = tmp_path / "scene.rrd"
    rc = main(["view", str(root), "--scene", "scene-0000", "-o", str(rrd), "--png-dir", str(tmp_path / "png"),
               "--no-progress"])
    assert rc == 0
    assert f"rerun {rrd}" in capsys.readouterr().out
    assert verify(rrd).returncode == 0
    rows = entity_rows(rrd)
    assert counts(rows, "/world/gt/boxes", "Boxes3D:centers") == [5, 6, 5, 6]
    assert not any(e.startswith("/world/pred") or e.startswith("/metrics") for e in rows)
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == [
        "scene-0000_002_bev.png", "scene-0000_002_cameras.png"]


def test_view_default_scene_without_images(tmp_path, capsys):
    root = fake_dataset(tmp_path / "ds")
    rrd = tmp_path / "out" / "first.rrd"
    assert main(["view", "--data", str(root), "-o", str(rrd), "--no-images", "--no-progress"]) == 0
    assert f"open the recording with: rerun {rrd}" in capsys.readouterr().out
    rows = entity_rows(rrd)
    assert "/world/ego/CAM_FRONT/image" not in rows and rows  # the first scene, its boxes but no images


def test_view_writes_nowhere_unasked(tmp_path, monkeypatch, capsys):
    root = fake_dataset(tmp_path / "ds")
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    assert main(["view", str(root), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == ("simscenes view: error: nothing to write: give -o FILE.rrd (a rerun recording) and/or "
                   "--png-dir DIR (pictures)\n")
    assert list(work.iterdir()) == []


@pytest.mark.parametrize("argv, message", [
    (["validate"], "give the dataset: --data DIR (or DIR)"),
    (["validate", "A", "--data", "B"], "two datasets given (A and --data B); give one"),
    (["stats", "--data", "nowhere/x"], None),
])
def test_dataset_argument_positional_or_data(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    if message is not None:
        assert err == f"simscenes {argv[0]}: error: {message}\n"
    else:
        assert "nowhere/x" in err  # --data reached the command


def test_validate_reads_data_as_the_positional(tmp_path, capsys):
    root = fake_dataset(tmp_path / "ds")
    results = []
    for argv in (["validate", str(root)], ["validate", "--data", str(root)], ["validate", str(root), "--data", str(root)]):
        rc = main(argv)
        results.append((rc, capsys.readouterr().out))
    assert results[0] == results[1] == results[2]


def test_view_bad_folder_is_one_line(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nowhere"), "-o", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("simscenes view: error: dataset root") and err.count("\n") == 1
