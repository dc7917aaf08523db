"""The rerun recording: passes `rerun rrd verify` and holds the expected entities, counted by hand."""
import numpy as np
import pytest
from rerun.chunk import RrdReader
from rrd_reading import counts, entity_rows, logged_as, verify
from viz_fixtures import CAR_TRACK, fake_dataset, fake_results

from vip3d.viz.colors import track_color
from vip3d.viz.outputs import VisualizeRequest, visualize
from vip3d.viz.results import load_results
from vip3d.viz.scene import DatasetView

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    root = fake_dataset(tmp / "ds")
    results = load_results(fake_results(root, tmp / "results.json"))
    req = VisualizeRequest(scene=None, recording=tmp / "out" / "pred.rrd", progress=False)
    visualize(DatasetView(root), results, req)
    return tmp / "out" / "pred.rrd"


def test_rerun_verifies_the_file(written):
    done = verify(written)
    assert done.returncode == 0, done.stderr
    assert "1 file verified without error" in done.stdout + done.stderr
    assert sorted(p.name for p in written.parent.iterdir()) == ["pred.rrd"]  # no temp file left


def test_blueprint_and_recording_stores(written):
    reader = RrdReader(written)
    assert [r.recording_id for r in reader.recordings()] == ["scene-0000"]
    (blueprint,) = reader.blueprints()
    origins, kinds = [], []
    for chunk in reader.stream(store=blueprint).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins += batch.column("ViewBlueprint:space_origin").to_pylist()
            kinds += batch.column("ViewBlueprint:class_identifier").to_pylist()
    # One 3D view of the world, a metrics plot and the six cameras.
    assert sorted(o[0] for o in origins) == sorted(["/world", "/metrics"] + [f"/world/ego/{c}" for c in CAMERAS])
    assert sorted(k[0] for k in kinds) == ["2D"] * 6 + ["3D", "TimeSeries"]


def test_map_and_cameras(written):
    rows = entity_rows(written)
    for layer in ("lanes", "lane_connectors", "crosswalks"):
        assert counts(rows, f"/world/map/{layer}", "LineStrips3D:strips") == [1]
    for cam in CAMERAS:
        assert len(rows[f"/world/ego/{cam}/image"]["EncodedImage:blob"]) == 4
        K = np.array(rows[f"/world/ego/{cam}"]["Pinhole:image_from_camera"][0]).reshape(3, 3).T
        assert K[0, 0] > 0 and K[2, 2] == 1.0
    # Keyframe 0: the ego at global (600, 1200), and CAM_FRONT's K scaled to 200 px wide.
    assert rows["/world/ego"]["Transform3D:translation"][0][0] == pytest.approx([600.0, 1200.0, 0.0])
    K = np.array(rows["/world/ego/CAM_FRONT"]["Pinhole:image_from_camera"][0]).reshape(3, 3).T
    assert K[0, 0] == pytest.approx(1266.42 * 200 / 1600) and K[0, 2] == pytest.approx(816.27 / 8)
    # CAM_FRONT looks along ego +x with OpenCV axes: image right = ego -y, image down = ego -z.
    R = np.array(rows["/world/ego/CAM_FRONT"]["Transform3D:mat3x3"][0]).reshape(3, 3).T  # column-major
    np.testing.assert_allclose(R, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-6)
    # The car ahead (10 m in front at keyframe 0) projects into the front camera: 12 edges.
    assert counts(rows, "/world/ego/CAM_FRONT/gt_boxes", "LineStrips2D:strips")[0] >= 12


def test_ground_truth_and_cues(written):
    rows = entity_rows(written)
    assert counts(rows, "/world/gt/boxes", "Boxes3D:centers") == [5, 6, 5, 6]
    labels = rows["/world/gt/boxes"]["Boxes3D:labels"]
    # Cue state, then the simulator's intent where a cue would announce it (the car ahead turns left).
    assert "veh 0 L (left)" in labels[0] and "veh 1 BRK" in labels[1] and "obj 4" in labels[0]
    # Futures of vehicles and pedestrians with a next annotation (none at the last keyframe).
    assert counts(rows, "/world/gt/futures", "LineStrips3D:strips") == [4, 5, 4, 0]
    # The car's left indicators (2 points) blink on even keyframes; the truck brakes from keyframe 1.
    assert counts(rows, "/world/gt/cues/indicators", "Points3D:positions") == [2, 0, 2, 0]
    assert counts(rows, "/world/gt/cues/brakes", "Points3D:positions") == [0, 2, 2, 2]
    assert counts(rows, "/world/gt/cues/heads", "Arrows3D:vectors") == [1, 1, 1, 1]
    head = rows["/world/gt/cues/heads"]["Arrows3D:vectors"][0][0]
    assert head == pytest.approx([np.cos(1.0), np.sin(1.0), 0.0])


def test_predictions_and_metrics(written):
    rows = entity_rows(written)
    # The 0.1-score ghost is below the 0.3 threshold: 2 boxes, 2 agents x 3 modes.
    assert counts(rows, "/world/pred/boxes", "Boxes3D:centers") == [2, 2, 2, 2]
    assert counts(rows, "/world/pred/trajectories", "LineStrips3D:strips") == [6, 6, 6, 6]
    assert rows["/world/pred/boxes"]["Boxes3D:labels"][0] == ["#7 0.90", "#3 0.80"]
    r, g, b = track_color(CAR_TRACK)
    assert rows["/world/pred/boxes"]["Boxes3D:colors"][0][0] == (r << 24) | (g << 16) | (b << 8) | 255
    # Mode widths grow with the mode score: 0.6 is the best mode, 0.1 / 0.6 of it is the thinnest.
    radii = rows["/world/pred/trajectories"]["LineStrips3D:radii"][0][:3]
    assert radii == pytest.approx([0.12, 0.03 + 0.09 * 0.5, 0.03 + 0.09 / 6])
    # Vehicles + pedestrians per keyframe (the cone is not ground truth) and 2 matches each.
    assert [v[0] for v in rows["/metrics/num_gt"]["Scalars:scalars"]] == [4, 5, 4, 5]
    assert [v[0] for v in rows["/metrics/num_matched"]["Scalars:scalars"]] == [2, 2, 2, 2]
    assert "/metrics/min_fde_m" not in rows  # no agent has a full 12-step future in 4 keyframes


def test_calibrations_are_logged_once_as_static(written):
    """Every camera's Transform3D and Pinhole, and the lidar's Transform3D, in static rows only, once."""
    kinds, rows = logged_as(written), entity_rows(written)
    for sensor in CAMERAS + ("LIDAR_TOP",):
        comps = [c for c in kinds[f"/world/ego/{sensor}"] if c.split(":")[0] in ("Transform3D", "Pinhole")]
        assert "Transform3D:translation" in comps and (sensor == "LIDAR_TOP" or "Pinhole:image_from_camera" in comps)
        for c in comps:
            assert kinds[f"/world/ego/{sensor}"][c] == {"static"}, (sensor, c)
            assert len(rows[f"/world/ego/{sensor}"][c]) == 1, (sensor, c)
    # The fake rig's lidar sits at (0.94, 0, 1.84) in the ego frame, unrotated.
    assert rows["/world/ego/LIDAR_TOP"]["Transform3D:translation"][0][0] == pytest.approx([0.94, 0.0, 1.84])
    assert kinds["/world/ego"]["Transform3D:translation"] == {"temporal"}  # the ego still moves


def test_lidar_points_are_each_keyframes_cloud(written):
    rows = entity_rows(written)
    root = written.parent.parent / "ds"
    tables = root / "v1.0-fake"
    import json
    samples = sorted(json.loads((tables / "sample.json").read_text()), key=lambda s: s["timestamp"])
    sensors = {s["token"]: s["channel"] for s in json.loads((tables / "sensor.json").read_text())}
    calib = {c["token"]: sensors[c["sensor_token"]] for c in json.loads((tables / "calibrated_sensor.json").read_text())}
    clouds = {sd["sample_token"]: sd["filename"] for sd in json.loads((tables / "sample_data.json").read_text())
              if sd["is_key_frame"] and calib[sd["calibrated_sensor_token"]] == "LIDAR_TOP"}
    positions = rows["/world/ego/LIDAR_TOP/points"]["Points3D:positions"]
    assert len(positions) == len(samples) == 4
    for logged, sample in zip(positions, samples):
        xyz = np.fromfile(root / clouds[sample["token"]], dtype=np.float32).reshape(-1, 5)[:, :3]
        np.testing.assert_array_equal(np.array(logged, dtype=np.float32), xyz)


def test_a_camera_that_moves_against_the_lidar_frame_stays_per_keyframe(tmp_path):
    """Real nuScenes: a camera's ego pose differs from the lidar's, so its T_ego_cam changes between
    keyframes; that camera is logged every keyframe, the others still once."""
    import json

    from vip3d.viz.recording import static_sensors

    root = fake_dataset(tmp_path / "ds")
    tables = root / "v1.0-fake"
    sensors = {s["token"]: s["channel"] for s in json.loads((tables / "sensor.json").read_text())}
    calib = {c["token"]: sensors[c["sensor_token"]] for c in json.loads((tables / "calibrated_sensor.json").read_text())}
    samples = sorted(json.loads((tables / "sample.json").read_text()), key=lambda s: s["timestamp"])
    sd = next(d for d in json.loads((tables / "sample_data.json").read_text()) if d["is_key_frame"]
              and d["sample_token"] == samples[2]["token"] and calib[d["calibrated_sensor_token"]] == "CAM_FRONT")
    poses = json.loads((tables / "ego_pose.json").read_text())
    next(p for p in poses if p["token"] == sd["ego_pose_token"])["translation"][0] += 0.3  # 0.3 m further east
    (tables / "ego_pose.json").write_text(json.dumps(poses))
    scene = DatasetView(root).scene("scene-0000")
    assert static_sensors(scene) == (set(CAMERAS) - {"CAM_FRONT"}) | {"LIDAR_TOP"}
    rrd = tmp_path / "moved.rrd"
    visualize(DatasetView(root), None, VisualizeRequest(recording=rrd, progress=False))
    kinds, rows = logged_as(rrd), entity_rows(rrd)
    assert kinds["/world/ego/CAM_FRONT"]["Pinhole:image_from_camera"] == {"temporal"}
    xs = [t[0][0] for t in rows["/world/ego/CAM_FRONT"]["Transform3D:translation"]]
    assert len(xs) == 4 and xs[2] == pytest.approx(xs[0] + 0.3, abs=1e-5) and xs[1] == pytest.approx(xs[0])
    assert kinds["/world/ego/CAM_BACK"]["Pinhole:image_from_camera"] == {"static"}
