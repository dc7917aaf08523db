"""`simscenes view` on what `simscenes generate` writes (one short scene): entities match the tables."""
import json
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "vip3d" / "viz"))  # shared viz test helpers

from rrd_reading import counts, entity_rows, logged_as, verify  # noqa: E402

from simscenes.cli import main  # noqa: E402

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def test_view_of_a_generated_scene(tmp_path):
    root = tmp_path / "ds"
    assert main(["generate", "--out", str(root), "--scenes", "1", "--keyframes", "3", "--preset", "mini",
                 "--no-progress"]) == 0
    rrd = tmp_path / "scene.rrd"
    assert main(["view", str(root), "-o", str(rrd), "--no-progress"]) == 0
    assert verify(rrd).returncode == 0
    tables = next(root.glob("v1.0-*"))
    samples = sorted(json.loads((tables / "sample.json").read_text()), key=lambda s: s["timestamp"])
    per_sample = Counter(a["sample_token"] for a in json.loads((tables / "sample_annotation.json").read_text()))
    rows = entity_rows(rrd)
    assert counts(rows, "/world/gt/boxes", "Boxes3D:centers") == [per_sample[s["token"]] for s in samples]
    for cam in CAMERAS:
        assert len(rows[f"/world/ego/{cam}/image"]["EncodedImage:blob"]) == 3
    hd_map = json.loads(next((root / "maps" / "expansion").glob("*.json")).read_text())
    lanes = sum(1 for lane in hd_map["lane"] if hd_map["arcline_path_3"].get(lane["token"]))
    assert counts(rows, "/world/map/lanes", "LineStrips3D:strips") == [lanes] and lanes > 0
    assert counts(rows, "/world/map/crosswalks", "LineStrips3D:strips") == [len(hd_map["ped_crossing"])]
    # Calibrations once, static; each keyframe's LIDAR_TOP cloud, every point of its file.
    kinds = logged_as(rrd)
    for sensor in CAMERAS + ("LIDAR_TOP",):
        assert kinds[f"/world/ego/{sensor}"]["Transform3D:translation"] == {"static"}
        assert len(rows[f"/world/ego/{sensor}"]["Transform3D:translation"]) == 1
    assert all(kinds[f"/world/ego/{cam}"]["Pinhole:image_from_camera"] == {"static"} for cam in CAMERAS)
    data = {d["sample_token"]: d for d in json.loads((tables / "sample_data.json").read_text())
            if d["filename"].startswith("samples/LIDAR_TOP/")}
    sizes = [(root / data[s["token"]]["filename"]).stat().st_size // 20 for s in samples]  # 5 float32 a point
    assert counts(rows, "/world/ego/LIDAR_TOP/points", "Points3D:positions") == sizes and min(sizes) > 1000
