"""`simscenes view`: a ground-truth-only recording of one scene (on the fake nuScenes-layout dataset)."""
import sys
from pathlib import Path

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


def test_view_default_scene_and_output(tmp_path, monkeypatch, capsys):
    root = fake_dataset(tmp_path / "ds")
    monkeypatch.chdir(tmp_path)
    assert main(["view", str(root), "--no-images", "--no-progress"]) == 0
    assert (tmp_path / "scene-0000.rrd").is_file()
    assert "/world/ego/CAM_FRONT/image" not in entity_rows(tmp_path / "scene-0000.rrd")


def test_view_bad_folder_is_one_line(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nowhere"), "-o", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("simscenes view: error: dataset root") and err.count("\n") == 1
