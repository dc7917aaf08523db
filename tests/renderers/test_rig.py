"""The camera rig: sizes, scaled intrinsics, placements and axis conventions, by hand-computed values."""
import math

import numpy as np
import pytest

from renderers.rig import CAMERA_NAMES, nuscenes_rig


def test_names_order_and_size():
    rig = nuscenes_rig()
    assert rig.names == CAMERA_NAMES
    assert all((c.width, c.height) == (400, 225) for c in rig)
    full = nuscenes_rig(1.0)
    assert (full.cameras[0].width, full.cameras[0].height) == (1600, 900)


def test_intrinsics_scaled():
    K = nuscenes_rig(0.25)["CAM_FRONT"].K
    np.testing.assert_allclose(K, [[1266.42 / 4, 0, 816.27 / 4], [0, 1266.42 / 4, 491.51 / 4], [0, 0, 1]])
    assert nuscenes_rig(0.25)["CAM_BACK"].K[0, 0] == pytest.approx(809.22 / 4)


@pytest.mark.parametrize(
    "name,yaw_deg,t",
    [
        ("CAM_FRONT", 0, (1.701, 0.016, 1.511)),
        ("CAM_FRONT_RIGHT", -55, (1.551, -0.493, 1.496)),
        ("CAM_FRONT_LEFT", 55, (1.524, 0.495, 1.509)),
        ("CAM_BACK", 180, (0.028, 0.003, 1.579)),
        ("CAM_BACK_LEFT", 110, (1.036, 0.485, 1.591)),
        ("CAM_BACK_RIGHT", -110, (1.015, -0.481, 1.562)),
    ],
)
def test_extrinsics(name, yaw_deg, t):
    cam = nuscenes_rig()[name]
    T = cam.T_ego_cam
    np.testing.assert_allclose(T[:3, 3], t)
    yaw = math.radians(yaw_deg)
    # optical axis (cam z) is level and points along the camera yaw; cam y (down) is ego -z.
    np.testing.assert_allclose(T[:3, 2], [math.cos(yaw), math.sin(yaw), 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)
    # cam x (image right) is the optical axis turned 90 deg clockwise seen from above.
    np.testing.assert_allclose(T[:3, 0], [math.sin(yaw), -math.cos(yaw), 0], atol=1e-12)
    # a point 10 m along the optical axis at camera height projects to the principal point.
    p = np.array([*(np.array(t) + 10 * np.array([math.cos(yaw), math.sin(yaw), 0])), 1.0])
    uvw = cam.ego_to_image() @ p
    np.testing.assert_allclose(uvw[:2] / uvw[2], cam.K[:2, 2], atol=1e-9)
    assert uvw[2] == pytest.approx(10.0)


def test_front_camera_left_is_image_left():
    cam = nuscenes_rig()["CAM_FRONT"]
    (u_left, v_up), _ = cam.project_ego(np.array([[11.701, 1.016, 2.511]]))[0][0], None
    # 1 m left and 1 m up at 10 m: 1266.42/4/10 = 31.66 px left of and above the principal point.
    assert u_left == pytest.approx(816.27 / 4 - 31.6605, abs=1e-3)
    assert v_up == pytest.approx(491.51 / 4 - 31.6605, abs=1e-3)
