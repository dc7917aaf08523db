"""nuscenes-devkit 1.2.0 reads what the writer writes (the hand-built scene; the generated dataset
is opened by the devkit in test_generate.py)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from test_writer_fakes import write_fake_dataset

nuscenes = pytest.importorskip("nuscenes",
                               reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
from nuscenes.nuscenes import NuScenes  # noqa: E402
from nuscenes.utils.geometry_utils import view_points  # noqa: E402

VERSION = "v1.0-test"


@pytest.fixture(scope="module")
def nusc_and_frames(tmp_path_factory):
    root = tmp_path_factory.mktemp("devkit_ds")
    frames, _rig = write_fake_dataset(root, VERSION)
    return NuScenes(version=VERSION, dataroot=str(root), verbose=False), frames


def test_devkit_lists_scene_samples_annotations(nusc_and_frames):
    nusc, _ = nusc_and_frames
    assert [s["name"] for s in nusc.scene] == ["scene-0000"]
    sample = nusc.get("sample", nusc.scene[0]["first_sample_token"])
    assert sorted(sample["data"]) == sorted(["CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK",
                                             "CAM_BACK_LEFT", "CAM_BACK_RIGHT", "LIDAR_TOP"])
    assert len(sample["anns"]) == 3
    names = sorted(nusc.get("sample_annotation", a)["category_name"] for a in sample["anns"])
    assert names == ["human.pedestrian.adult", "vehicle.car", "vehicle.truck"]
    # The devkit's own velocity estimate (centre differences over time) matches the written one.
    car = next(a for a in sample["anns"] if nusc.get("sample_annotation", a)["category_name"] == "vehicle.car")
    assert np.allclose(nusc.box_velocity(car)[:2], [5.0, 0.0], atol=1e-6)


def test_get_sample_data_box_projects_onto_instance_pixels(nusc_and_frames):
    """Box corners from get_sample_data + view_points enclose car 1's mask in CAM_FRONT."""
    nusc, frames = nusc_and_frames
    sample = nusc.get("sample", nusc.scene[0]["first_sample_token"])
    _path, boxes, K = nusc.get_sample_data(sample["data"]["CAM_FRONT"])
    car = next(b for b in boxes if b.name == "vehicle.car")
    corners = view_points(car.corners(), K, normalize=True)[:2]
    mask = frames[0][0].instance == 1
    vs, us = np.nonzero(mask)
    # The mask's extent equals the projected box's (visible faces only, so within 1 px).
    assert abs(us.min() - corners[0].min()) < 1.5 and abs(us.max() - corners[0].max()) < 1.5
    assert abs(vs.min() - corners[1].min()) < 1.5 and abs(vs.max() - corners[1].max()) < 1.5


def test_render_sample_data_writes_images(nusc_and_frames, tmp_path):
    nusc, _ = nusc_and_frames
    sample = nusc.get("sample", nusc.scene[0]["first_sample_token"])
    cam_png, lidar_png = tmp_path / "cam.png", tmp_path / "lidar.png"
    nusc.render_sample_data(sample["data"]["CAM_FRONT"], out_path=str(cam_png), verbose=False)
    nusc.render_sample_data(sample["data"]["LIDAR_TOP"], out_path=str(lidar_png), underlay_map=False,
                            verbose=False)
    assert cam_png.stat().st_size > 5000 and lidar_png.stat().st_size > 5000
