"""The viewer's reading of a dataset: keyframes, futures, cues, map layers (fake dataset, hand values)."""
import numpy as np
import pytest
from viz_fixtures import fake_dataset

from vip3d.errors import UserError
from vip3d.viz.scene import DatasetView


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return DatasetView(fake_dataset(tmp_path_factory.mktemp("ds"))).scene("scene-0000")


def test_keyframes_and_ego(scene):
    assert [f.index for f in scene.frames] == [0, 1, 2, 3]
    # truck_late only in 1..3, car_gap skips keyframe 2: 6 instances, cone included.
    assert [len(f.agents) for f in scene.frames] == [5, 6, 5, 6]
    np.testing.assert_allclose(scene.frames[2].T_global_ego[:3, 3], [605.0, 1200.0, 0.0])
    assert [c.name for c in scene.frames[0].cameras] == [
        "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"]
    assert scene.frames[0].timestamp_us == 1_700_000_000_000_000


def test_futures_follow_the_next_chain(scene):
    car = next(a for a in scene.frames[0].agents if a.instance_index == 0)  # car_ahead
    np.testing.assert_allclose(car.future_xy[:3], [[612.0, 1200.0], [614.0, 1200.0], [616.0, 1200.0]])
    assert car.future_valid.tolist() == [True] * 3 + [False] * 9
    gap = next(a for a in scene.frames[1].agents if a.category == "vehicle.car" and a.yaw != 0.0
               and a.translation[0] < 600)  # car_gap: next annotation is keyframe 3, two steps on
    assert gap.future_valid[:3].tolist() == [False, True, False]
    np.testing.assert_allclose(gap.future_xy[1], [600.0 - 12.0 - 3.0, 1200.0 - 3.5])


def test_cues_and_labels(scene):
    by_cat = {a.category: a for a in scene.frames[1].agents if a.category != "vehicle.car"}
    car = next(a for a in scene.frames[1].agents if a.instance_index == 0)
    assert car.cue.label() == "L" and car.cue.indicator_lit is False  # blinks on even keyframes
    assert by_cat["vehicle.truck"].cue.label() == "BRK"
    assert by_cat["human.pedestrian.adult"].cue.head_yaw == 1.0
    assert by_cat["movable_object.trafficcone"].class_name == "other"


def test_map_layers(scene):
    m = scene.map
    assert (len(m.lanes), len(m.lane_connectors), len(m.crosswalks)) == (1, 1, 1)
    np.testing.assert_allclose(m.lanes[0][[0, -1]], [[590.0, 1200.0], [670.0, 1200.0]], atol=1e-9)
    # A quarter circle of radius 10 to the left from (670, 1200) heading east ends at (680, 1210).
    np.testing.assert_allclose(m.lane_connectors[0][-1], [680.0, 1210.0], atol=1e-9)
    assert m.crosswalks[0].shape == (5, 2) and (m.crosswalks[0][0] == m.crosswalks[0][-1]).all()


def test_unknown_scene_is_one_line(tmp_path):
    data = DatasetView(fake_dataset(tmp_path / "ds"))
    with pytest.raises(UserError, match="no scene named 'nope' .*scene-0000"):
        data.scene("nope")
