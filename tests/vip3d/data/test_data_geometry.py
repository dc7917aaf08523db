"""ego_to_image agrees with the raw calibration tables (devkit-style math), before and after resizing."""
import json

import numpy as np
import pytest
from fake_nuscenes import RIG

from vip3d.data.config import CAMERA_NAMES, DataConfig
from vip3d.data.dataset import FrameBuilder
from vip3d.data.images import ego_to_image, flip_camera, scale_intrinsics
from vip3d.data.nuscenes_reader import NuScenesReader


def _devkit_project(root, sample_token, channel, points_ego):
    """Pixels of ego points via the raw tables: translate, rotate by inv(q), K, divide (devkit style)."""
    from pyquaternion import Quaternion

    meta = root / "v1.0-fake"
    sd = {r["token"]: r for r in json.loads((meta / "sample_data.json").read_text())}
    cs = {r["token"]: r for r in json.loads((meta / "calibrated_sensor.json").read_text())}
    sensors = {r["token"]: r["channel"] for r in json.loads((meta / "sensor.json").read_text())}
    rec = next(r for r in sd.values() if r["sample_token"] == sample_token and r["is_key_frame"]
               and sensors[cs[r["calibrated_sensor_token"]]["sensor_token"]] == channel)
    c = cs[rec["calibrated_sensor_token"]]
    p = points_ego.T - np.asarray(c["translation"])[:, None]
    p = Quaternion(c["rotation"]).rotation_matrix.T @ p
    uvw = np.asarray(c["camera_intrinsic"]) @ p
    return (uvw[:2] / uvw[2:]).T, p[2]


def _project(P, points_ego):
    uvw = np.concatenate([points_ego, np.ones((len(points_ego), 1))], axis=1) @ P.T
    return uvw[:, :2] / uvw[:, 2:], uvw[:, 2]


def _points_in_front(T_ego_cam):
    """Ego points 10 m along the optical axis, offset 1 m right and 0.5 m down in the camera."""
    cam = np.array([[0.0, 0.0, 10.0], [1.0, 0.5, 10.0], [-2.0, -1.0, 20.0]])
    return cam @ T_ego_cam[:3, :3].T + T_ego_cam[:3, 3], cam


@pytest.mark.parametrize("fixture", ["fake_root_400", "fake_root_1600"])
def test_ego_to_image_matches_raw_calibration_after_resize(fixture, request):
    pytest.importorskip("pyquaternion")
    root = request.getfixturevalue(fixture)
    cfg = DataConfig(image_hw=(112, 200))
    frame = FrameBuilder(NuScenesReader(root), cfg).build("sample_0_1")
    src_w = 400 if fixture == "fake_root_400" else 1600
    src_h = 224 if fixture == "fake_root_400" else 900
    sx, sy = 200 / src_w, 112 / src_h
    for n, channel in enumerate(CAMERA_NAMES):
        P = frame.ego_to_image[0, n].double().numpy()
        T = frame.T_ego_cam[0, n].double().numpy()
        pts, cam = _points_in_front(T)
        uv, depth = _project(P, pts)
        uv_raw, depth_raw = _devkit_project(root, "sample_0_1", channel, pts)
        np.testing.assert_allclose(uv, uv_raw * [sx, sy], atol=2e-3)
        np.testing.assert_allclose(depth, depth_raw, atol=1e-4)
        # And by hand from the DESIGN.md rig: u = (f x / z + cx) at 1600 x 900, scaled.
        f, cx, cy = RIG[channel][:3]
        np.testing.assert_allclose(uv[1], [(f * 0.1 + cx) * 200 / 1600, (f * 0.05 + cy) * 112 / 900], atol=2e-3)
        np.testing.assert_allclose(frame.intrinsics[0, n, 0].double().numpy(), [f * 200 / 1600, 0, cx * 200 / 1600], atol=1e-3)


def test_ego_to_image_is_k_times_inverse_extrinsics():
    K = np.array([[100.0, 0, 50], [0, 90, 40], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera looking along ego +x
    T[:3, 3] = [1.5, 0.0, 1.6]
    P = ego_to_image(K, T)
    uv, z = _project(P, np.array([[11.5, -1.0, 1.6]]))  # 10 m ahead, 1 m to the right
    np.testing.assert_allclose(uv, [[100 * 0.1 + 50, 40]])
    assert z[0] == pytest.approx(10.0)
    np.testing.assert_allclose(scale_intrinsics(K, (400, 300), (150, 200)), [[50, 0, 25], [0, 45, 20], [0, 0, 1]])


def test_flipped_camera_sees_mirrored_point_at_mirrored_pixel():
    K = np.array([[100.0, 0, 47], [0, 90, 40], [0, 0, 1]])
    T = np.eye(4)
    a = np.radians(55)
    T[:3, :3] = np.stack([[np.sin(a), -np.cos(a), 0], [0, 0, -1], [np.cos(a), np.sin(a), 0]], axis=1)
    T[:3, 3] = [1.5, 0.5, 1.5]
    p = np.array([[8.0, 9.0, 0.5]])
    uv, _ = _project(ego_to_image(K, T), p)
    K2, T2 = flip_camera(K, T, width=200)
    uv2, _ = _project(ego_to_image(K2, T2), p * [1, -1, 1])
    np.testing.assert_allclose(uv2, [[200 - uv[0, 0], uv[0, 1]]])
    assert np.linalg.det(T2[:3, :3]) == pytest.approx(1.0)


def test_camera_with_its_own_ego_pose_maps_into_the_lidar_ego_frame(fake_copy):
    """Real nuScenes cameras fire at their own times: T_ego_cam goes through the camera's ego pose."""
    meta = fake_copy / "v1.0-fake"
    poses = json.loads((meta / "ego_pose.json").read_text())
    for p in poses:
        if p["token"] == "ep_0_CAM_BACK_2_0":  # CAM_BACK key frame of sample_0_2
            p["translation"][0] += 1.0  # the ego had driven 1 m further (scene 0 heads east)
    (meta / "ego_pose.json").write_text(json.dumps(poses))
    reader = NuScenesReader(fake_copy)
    cams = reader.sample("sample_0_2").cameras
    t_back = np.asarray(RIG["CAM_BACK"][3])
    np.testing.assert_allclose(cams["CAM_BACK"].T_ego_cam[:3, 3], t_back + [1.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(cams["CAM_FRONT"].T_ego_cam[:3, 3], RIG["CAM_FRONT"][3], atol=1e-9)


def test_box_centres_in_camera_frames_agree_with_the_devkit(fake_copy):
    """The devkit's get_sample_data (boxes in each camera frame) against our ego-frame ground truth."""
    nuscenes = pytest.importorskip("nuscenes.nuscenes",
                                   reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
    geometry_utils = pytest.importorskip("nuscenes.utils.geometry_utils",
                                         reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
    meta = fake_copy / "v1.0-fake"
    poses = json.loads((meta / "ego_pose.json").read_text())
    for p in poses:  # a camera that fired 0.7 m later than the lidar, like real nuScenes
        if p["token"] == "ep_1_CAM_FRONT_LEFT_3_0":
            p["translation"][1] += 0.7
    (meta / "ego_pose.json").write_text(json.dumps(poses))
    nusc = nuscenes.NuScenes(version="v1.0-fake", dataroot=str(fake_copy), verbose=False)
    reader = NuScenesReader(fake_copy)
    frame = FrameBuilder(reader, DataConfig(image_hw=(112, 200))).build("sample_1_3")
    sample = nusc.get("sample", "sample_1_3")
    n_valid = int(frame.gt_valid[0].sum())
    instance_rows = {reader.instance_tokens[int(i)]: r for r, i in enumerate(frame.gt_instance[0, :n_valid])}
    checked = 0
    for n, channel in enumerate(CAMERA_NAMES):
        _, boxes, K = nusc.get_sample_data(sample["data"][channel], box_vis_level=geometry_utils.BoxVisibility.NONE)
        T_cam_ego = np.linalg.inv(frame.T_ego_cam[0, n].double().numpy())
        for box in boxes:
            inst = nusc.get("sample_annotation", box.token)["instance_token"]
            if inst not in instance_rows:
                continue  # the cone
            centre_ego = frame.gt_boxes[0, instance_rows[inst], :3].double().numpy()
            np.testing.assert_allclose(T_cam_ego[:3, :3] @ centre_ego + T_cam_ego[:3, 3], box.center, atol=1e-4)
            checked += 1
        np.testing.assert_allclose(frame.intrinsics[0, n].double().numpy(), K, rtol=1e-6)
    assert checked == 6 * 5  # car_ahead, truck_late, ped, parked, car_gap in every camera


@pytest.mark.parametrize("fixture", ["fake_root_400", "fake_root_1600"])
def test_cropped_band_projection_matches_raw_calibration(fixture, request):
    """With crop_rows the rows above the band are cut and the band is resized: v -> (v - top) * sy."""
    pytest.importorskip("pyquaternion")
    root = request.getfixturevalue(fixture)
    cfg = DataConfig(image_hw=(112, 400), crop_rows=(0.3, 0.8))
    frame = FrameBuilder(NuScenesReader(root), cfg).build("sample_0_1")
    src_w, src_h = (400, 224) if fixture == "fake_root_400" else (1600, 900)
    assert frame.images.shape[-2:] == (112, 400)
    for n, channel in enumerate(CAMERA_NAMES):
        pts, _ = _points_in_front(frame.T_ego_cam[0, n].double().numpy())
        uv, _ = _project(frame.ego_to_image[0, n].double().numpy(), pts)
        uv_raw, _ = _devkit_project(root, "sample_0_1", channel, pts)
        expected = (uv_raw - [0.0, 0.3 * src_h]) * [400 / src_w, 112 / (0.5 * src_h)]
        np.testing.assert_allclose(uv, expected, atol=2e-3)


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_cropped_image_pixels_agree_with_cropped_intrinsics(tmp_path, suffix):
    """A bright square's centre lands where scale_intrinsics with the same crop maps its pixel."""
    from PIL import Image

    from vip3d.data.images import load_image

    src = np.zeros((224, 400, 3), np.uint8)
    src[120:140, 200:220] = 255  # centre (u, v) = (210, 130) in continuous pixel coordinates
    path = tmp_path / f"cam{suffix}"
    Image.fromarray(src).save(path, quality=95)
    K = np.array([[300.0, 0.0, 210.0], [0.0, 300.0, 130.0], [0.0, 0.0, 1.0]])  # principal point on the square
    for out_hw in [(112, 400), (56, 200)]:
        img = load_image(path, out_hw, expect_wh=(400, 224), crop_rows=(0.25, 0.75))
        assert img.shape == (*out_hw, 3)
        w = img[..., 0].astype(float)
        w = np.where(w > 128, w, 0.0)
        vv, uu = np.mgrid[:out_hw[0], :out_hw[1]] + 0.5  # pixel centres
        centre = [(uu * w).sum() / w.sum(), (vv * w).sum() / w.sum()]
        K2 = scale_intrinsics(K, (400, 224), out_hw, crop_rows=(0.25, 0.75))
        np.testing.assert_allclose(centre, K2[:2, 2], atol=0.3)
    np.testing.assert_allclose(scale_intrinsics(K, (400, 224), (56, 200), (0.25, 0.75))[1], [0, 150, (130 - 56) / 2])


def test_crop_rows_must_be_an_increasing_band_of_the_image():
    for bad in [(0.5, 0.5), (0.8, 0.3), (-0.1, 0.5), (0.2, 1.2), (0.1,)]:
        with pytest.raises(ValueError, match="crop_rows"):
            DataConfig(crop_rows=bad)
