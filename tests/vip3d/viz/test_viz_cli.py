"""`vip3d visualize` end to end on the fake dataset, and its one-line errors."""
import json

import pytest
from rrd_reading import verify
from viz_fixtures import fake_dataset, fake_results

from vip3d.cli import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    root = fake_dataset(tmp / "ds")
    return tmp, root, fake_results(root, tmp / "results.json")


def test_visualize_writes_recording_and_pictures(files, capsys):
    tmp, root, results = files
    rrd = tmp / "scene-0000.rrd"
    rc = main(["visualize", "--data", str(root), "--results", str(results), "-o", str(rrd), "--png-dir",
               str(tmp / "png"), "--keyframes", "0,-1", "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert str(rrd) in out and f"rerun {rrd}" in out
    assert verify(rrd).returncode == 0
    names = sorted(p.name for p in (tmp / "png").iterdir())
    assert names == ["scene-0000_000_bev.png", "scene-0000_000_cameras.png",
                     "scene-0000_003_bev.png", "scene-0000_003_cameras.png"]


@pytest.mark.parametrize("extra, message", [
    (["--scene", "scene-9999"], "no scene named 'scene-9999'"),
    (["--keyframes", "7"], "keyframe(s) [7] not in a scene of 4 keyframes"),
    (["--score-threshold", "2"], "--score-threshold 2.0: must be in [0, 1]"),
])
def test_user_errors_are_one_line(files, capsys, extra, message):
    tmp, root, results = files
    rc = main(["visualize", "--data", str(root), "--results", str(results), "--png-dir", str(tmp / "p2"),
               "--no-recording", "--no-progress"] + extra)
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err


def test_it_writes_nothing_unasked(files, capsys, tmp_path, monkeypatch):
    """As `simscenes view`: no -o and no --png-dir is one line, and nothing is written anywhere."""
    _, root, results = files
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in results.parent.iterdir())
    assert main(["visualize", "--data", str(root), "--results", str(results), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == ("vip3d visualize: error: nothing to write: give -o FILE.rrd (a rerun recording) and/or "
                   "--png-dir DIR (pictures)\n")
    assert list(tmp_path.iterdir()) == [] and sorted(p.name for p in results.parent.iterdir()) == before
    assert main(["visualize", "--data", str(root), "-o", "x.rrd", "--no-recording"]) == 2
    assert "--no-recording and -o contradict each other" in capsys.readouterr().err


def test_bad_results_file(files, capsys, tmp_path):
    _, root, _ = files
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"results": {"sample_0_0": [{"translation": [1, 2]}]}}))
    rc = main(["visualize", "--data", str(root), "--results", str(bad), "-o", str(tmp_path / "x.rrd")])
    err = capsys.readouterr().err
    assert rc == 2 and f"{bad}: sample sample_0_0, box 0: field 'detection_name'" in err
    assert not (tmp_path / "x.rrd").exists()


def test_metrics_table_goes_into_the_recording(files, tmp_path):
    from rrd_reading import entity_rows

    _, root, results = files
    (tmp_path / "metrics.json").write_text("{}")
    (tmp_path / "metrics.md").write_text("| metric | mean |\n|---|---:|\n| EPA | 0.5 |\n")
    rrd = tmp_path / "m.rrd"
    assert main(["visualize", "--data", str(root), "--results", str(results), "-o", str(rrd),
                 "--metrics", str(tmp_path / "metrics.json"), "--no-images", "--no-progress"]) == 0
    assert verify(rrd).returncode == 0
    assert entity_rows(rrd)["/summary"]["TextDocument:text"] == [["| metric | mean |\n|---|---:|\n| EPA | 0.5 |\n"]]


def test_metrics_without_table_is_an_error(files, tmp_path, capsys):
    _, root, results = files
    (tmp_path / "metrics.json").write_text("{}")
    assert main(["visualize", "--data", str(root), "--results", str(results), "-o", str(tmp_path / "m.rrd"),
                 "--metrics", str(tmp_path / "metrics.json")]) == 2
    assert "metrics.md: no Markdown table beside" in capsys.readouterr().err
