"""NuScenesReader on the fake dataset: order, sweeps, poses, classes, futures/past, velocity, splits."""
import json
import math

import numpy as np
import pytest
from fake_nuscenes import KEYFRAME_US, cut_velocity_neighbours

from vip3d.data.nuscenes_reader import NuScenesReader, category_label
from vip3d.data.splits import _official_splits, fallback_splits, resolve_splits, split_scene_names


@pytest.fixture(scope="module")
def reader(fake_root):
    return NuScenesReader(fake_root)


def _ann(reader, scene, k, name):
    """The annotation of fake agent ``name`` at keyframe k of a scene."""
    return next(a for a in reader.annotations(f"sample_{scene}_{k}") if a.instance_token == f"inst_{scene}_{name}")


def test_samples_in_order_and_sweeps_ignored(reader):
    assert reader.version == "v1.0-fake"
    assert reader.scene_names() == ["scene-0000", "scene-0001"]
    assert reader.scene("scene-0001").sample_tokens == tuple(f"sample_1_{k}" for k in range(6))
    times = [reader.sample(t).timestamp_us for t in reader.scene("scene-0000").sample_tokens]
    assert np.all(np.diff(times) == KEYFRAME_US)
    # 2 sweeps per channel between keyframes exist in sample_data.json; only key frames are kept.
    assert all(len(reader.sample_data[t]) == 7 for t in reader.scene("scene-0000").sample_tokens)
    assert all(sd["token"].endswith("_0") and sd["is_key_frame"]
               for chans in reader.sample_data.values() for sd in chans.values())
    s = reader.sample("sample_1_4")
    assert (s.index, s.scene_name, s.location) == (4, "scene-0001", "fake-town")
    assert s.cameras["CAM_BACK"].path.name == f"scene-0001__CAM_BACK__{s.timestamp_us}.jpg"
    assert (s.cameras["CAM_FRONT"].width, s.cameras["CAM_FRONT"].height) == (200, 112)


def test_sample_matches_devkit_sample_data(fake_root, reader):
    nuscenes = pytest.importorskip("nuscenes.nuscenes",
                                   reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
    nusc = nuscenes.NuScenes(version="v1.0-fake", dataroot=str(fake_root), verbose=False)
    for rec in nusc.sample:
        ours = {ch: sd["token"] for ch, sd in reader.sample_data[rec["token"]].items()}
        assert ours == rec["data"]


def test_ego_pose_is_lidar_pose(reader):
    # Scene 1 starts at (650, 1150) heading north; 5 m/s for 2 keyframes (1 s) -> (650, 1155).
    T = reader.sample("sample_1_2").T_global_ego
    np.testing.assert_allclose(T[:3, 3], [650.0, 1155.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_categories_map_to_classes(reader):
    assert category_label("vehicle.bus.rigid") == 0 and category_label("human.pedestrian.adult") == 1
    assert category_label("movable_object.trafficcone") is None and category_label("animal") is None
    anns = {a.instance_token.split("_", 2)[2]: a for a in reader.annotations("sample_0_0")}
    # truck_late is not annotated at k=0, the cone is not a vip3d class; parked cars stay vehicles.
    assert set(anns) == {"car_ahead", "ped", "parked", "car_gap"}
    assert {n: a.label for n, a in anns.items()} == {"car_ahead": 0, "ped": 1, "parked": 0, "car_gap": 0}
    assert anns["parked"].attributes == ("vehicle.parked",)
    assert anns["car_ahead"].instance_index == reader.instance_tokens.index("inst_0_car_ahead")


def test_future_and_past_follow_the_annotation_chain(reader):
    # car_ahead, scene 0: x = 600 + 10 + 2 k, y = 1200; at k = 1 the future covers k = 2..5.
    xy, ok = reader.trajectory(_ann(reader, 0, 1, "car_ahead").token, 12)
    assert ok.tolist() == [True] * 4 + [False] * 8
    np.testing.assert_allclose(xy[:4], [[614, 1200], [616, 1200], [618, 1200], [620, 1200]])
    assert not xy[4:].any()
    # car_gap is not annotated at k = 2: that slot stays invalid, later ones are placed by offset.
    xy, ok = reader.trajectory(_ann(reader, 0, 1, "car_gap").token, 3)
    assert ok.tolist() == [False, True, True]
    np.testing.assert_allclose(xy[1:], [[600 - 12 - 3, 1196.5], [600 - 12 - 4, 1196.5]])
    past, ok = reader.trajectory(_ann(reader, 0, 3, "car_gap").token, 4, forward=False)
    assert ok.tolist() == [False, True, True, False]  # k = 2 missing, k = 1, k = 0, before the scene
    np.testing.assert_allclose(past[1:3], [[600 - 13, 1196.5], [600 - 12, 1196.5]])
    # The scene's last keyframe has no future; truck_late's chain ends at k = 3.
    assert not reader.trajectory(_ann(reader, 0, 5, "ped").token, 12)[1].any()
    assert reader.trajectory(_ann(reader, 1, 1, "truck_late").token, 12)[1].tolist() == [True, True] + [False] * 10


def test_velocity_from_neighbours_like_the_devkit(reader):
    # No velocity field in the fake tables: central differences, one-sided at chain ends.
    np.testing.assert_allclose(_ann(reader, 0, 2, "car_ahead").velocity, [4.0, 0.0])
    np.testing.assert_allclose(_ann(reader, 0, 0, "car_ahead").velocity, [4.0, 0.0])
    np.testing.assert_allclose(_ann(reader, 1, 2, "car_ahead").velocity, [0.0, 4.0], atol=1e-9)  # heading north
    np.testing.assert_allclose(_ann(reader, 0, 3, "car_gap").velocity, [-2.0, 0.0])  # k=1 -> k=4 over 1.5 s
    np.testing.assert_allclose(_ann(reader, 0, 1, "parked").velocity, [0.0, 0.0])
    a = _ann(reader, 1, 0, "ped")
    assert a.yaw == pytest.approx(math.pi) and a.size_wlh.tolist() == [0.6, 0.7, 1.75]


def test_velocity_field_wins_when_present(fake_copy):
    path = fake_copy / "v1.0-fake" / "sample_annotation.json"
    anns = json.loads(path.read_text())
    for a in anns:
        a["velocity"] = [1.5, -2.5]
    path.write_text(json.dumps(anns))
    a = NuScenesReader(fake_copy).annotations("sample_0_2")[0]
    np.testing.assert_allclose(a.velocity, [1.5, -2.5])


def test_velocity_unknown_is_nan_like_the_devkit(fake_copy):
    cut_velocity_neighbours(fake_copy)
    reader = NuScenesReader(fake_copy)
    assert np.isnan(_ann(reader, 1, 1, "truck_late").velocity).all()  # no neighbour at all
    assert np.isnan(_ann(reader, 0, 0, "car_gap").velocity).all()  # its only neighbour 2 s away
    np.testing.assert_allclose(_ann(reader, 1, 2, "truck_late").velocity, _ann(reader, 1, 3, "truck_late").velocity)
    np.testing.assert_allclose(_ann(reader, 0, 1, "car_gap").velocity, [-2.0, 0.0])  # k=0 -> k=3 over 1.5 s


def test_splits_file_then_fallback(fake_copy):
    reader = NuScenesReader(fake_copy)
    assert resolve_splits(reader) == {"train": ["scene-0000"], "val": ["scene-0001"]}
    assert split_scene_names(reader, "all") == ["scene-0000", "scene-0001"]
    (fake_copy / "v1.0-fake" / "simscenes_splits.json").unlink()
    with pytest.warns(UserWarning, match="last 20%"):
        assert resolve_splits(NuScenesReader(fake_copy)) == {"train": ["scene-0000"], "val": ["scene-0001"]}
    assert fallback_splits(["e", "a", "c", "b", "d", "f"]) == {"train": ["a", "b", "c", "d"], "val": ["e", "f"]}
    assert fallback_splits(["only"]) == {"train": ["only"], "val": []}


def test_official_splits_for_real_nuscenes_names():
    pytest.importorskip("nuscenes.utils.splits",
                        reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
    assert _official_splits("v1.0-mini", {"scene-0061", "scene-0103"}) == {
        "train": ["scene-0061"], "val": ["scene-0103"]}
    assert _official_splits("v1.0-mini", {"scene-0061", "my-scene"}) is None
