"""The nuScenes writer on a hand-built scene: tables, links, point cloud, counts, calibration."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_writer_fakes import write_fake_dataset

from simscenes.lidar import T_ego_lidar, depth_to_cloud, points_in_boxes
from simscenes.writer.dataset import split_scenes
from simscenes.writer.geometry import (matrix_from_quaternion, pose_matrix, quaternion_from_matrix,
                                       quaternion_from_yaw)
from simscenes.writer.static_tables import visibility_token

VERSION = "v1.0-test"


@pytest.fixture(scope="module")
def fake_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("fake_ds")
    frames, rig = write_fake_dataset(root, VERSION)
    tables = {p.stem: json.loads(p.read_text()) for p in (root / VERSION).glob("*.json")}
    return root, tables, frames, rig


def test_quaternions_round_trip_and_yaw():
    q = quaternion_from_yaw(math.pi / 2)
    assert np.allclose(q, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    R = matrix_from_quaternion(q)
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(quaternion_from_matrix(R), q)
    # A camera looking along ego +x has cam z = ego x: the rotation maps (0,0,1) to (1,0,0).
    R_cam = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    assert np.allclose(matrix_from_quaternion(quaternion_from_matrix(R_cam)), R_cam)
    assert np.allclose(quaternion_from_matrix(R_cam), [0.5, -0.5, 0.5, -0.5])


def test_visibility_bins_are_nuscenes():
    assert [visibility_token(f) for f in (0.0, 0.39, 0.4, 0.59, 0.6, 0.8, 1.0)] == ["1", "1", "2", "2", "3", "4", "4"]


def test_points_in_boxes_hand_made():
    pts = np.array([[0.0, 0.0, 0.5], [2.2, 0.0, 0.5], [0.0, 2.2, 0.5], [0.0, 0.0, 1.2]])
    # 4.5 m long along +y (yaw 90 deg), 1.8 wide, 1 m tall, centre at z 0.5.
    inside = points_in_boxes(pts, np.array([[0.0, 0.0, 0.5]]), np.array([[1.8, 4.5, 1.0]]), np.array([math.pi / 2]))
    assert inside.tolist() == [[True, False, True, False]]


def test_split_is_80_20_deterministic_and_never_empty():
    names = [f"scene-{i:04d}" for i in range(10)]
    s = split_scenes(names, 0.8, 3)
    assert len(s["train"]) == 8 and len(s["val"]) == 2 and set(s["train"]) | set(s["val"]) == set(names)
    assert s == split_scenes(names, 0.8, 3)
    two = split_scenes(names[:2], 0.8, 3)
    assert len(two["train"]) == 1 and len(two["val"]) == 1


def test_table_counts_and_links(fake_dataset):
    _root, t, _frames, _rig = fake_dataset
    assert len(t["sample"]) == 4 and len(t["sample_data"]) == 28 and len(t["ego_pose"]) == 28
    assert len(t["calibrated_sensor"]) == 7 and len(t["sensor"]) == 7
    # Agents 1-3 are seen in all 4 keyframes; the hidden cone (4) and the far car (5) are not annotated.
    assert len(t["instance"]) == 3 and len(t["sample_annotation"]) == 12
    assert len(t["simscenes_cues"]) == 12 and len(t["simscenes_intents"]) == 3
    samples = t["sample"]
    assert samples[0]["prev"] == "" and samples[-1]["next"] == ""
    assert [s["next"] for s in samples[:-1]] == [s["token"] for s in samples[1:]]
    assert [s["timestamp"] for s in samples] == [1_000_000, 1_500_000, 2_000_000, 2_500_000]
    scene = t["scene"][0]
    assert scene["first_sample_token"] == samples[0]["token"] and scene["nbr_samples"] == 4
    assert all(len(tok) == 32 and int(tok, 16) >= 0 for tok in (s["token"] for s in samples))
    inst = {i["token"]: i for i in t["instance"]}
    for ann in t["sample_annotation"]:
        assert inst[ann["instance_token"]]["nbr_annotations"] == 4
    vis = sorted({a["visibility_token"] for a in t["sample_annotation"]})
    assert vis == ["1", "2", "4"]
    assert t["log"][0]["location"] == "town-test" and t["map"][0]["log_tokens"] == [t["log"][0]["token"]]
    cues = [c for c in t["simscenes_cues"] if c["turn_signal"] == "left"]
    assert len(cues) == 4 and [c["indicator_lit"] for c in cues] == [True, False, True, False]


def test_lidar_points_and_counts(fake_dataset):
    """Ground points lie at z = 0 in the global frame; car 1's count equals the points that hit it."""
    root, t, frames, rig = fake_dataset
    sd = [s for s in t["sample_data"] if s["fileformat"] == "pcd"][0]
    pts = np.fromfile(root / sd["filename"], dtype=np.float32).reshape(-1, 5)
    cloud = depth_to_cloud(rig, [f.depth for f in frames[0]], [f.rgb for f in frames[0]],
                           [f.instance for f in frames[0]], 2, 80.0)
    assert np.array_equal(pts, cloud.points)
    pose = next(p for p in t["ego_pose"] if p["token"] == sd["ego_pose_token"])
    T = pose_matrix(pose["translation"], pose["rotation"]) @ T_ego_lidar()
    g = pts[:, :3] @ T[:3, :3].T + T[:3, 3]
    ground = cloud.instance == 0
    assert ground.sum() > 500 and np.abs(g[ground, 2]).max() < 2e-3
    assert set(np.unique(pts[:, 4])) <= set(range(32))
    first = {a["instance_token"]: a for a in t["sample_annotation"] if a["sample_token"] == sd["sample_token"]}
    car_ann = next(a for a in first.values() if a["size"] == [1.8, 4.5, 1.6])
    assert car_ann["num_lidar_pts"] == int((cloud.instance == 1).sum()) > 20


def test_calibration_projects_box_centre_onto_its_pixels(fake_dataset):
    """Annotation centre -> ego (ego_pose) -> camera (calibrated_sensor) -> K lands on instance 1."""
    _root, t, frames, rig = fake_dataset
    sd = next(s for s in t["sample_data"] if "CAM_FRONT__" in s["filename"])
    cs = next(c for c in t["calibrated_sensor"] if c["token"] == sd["calibrated_sensor_token"])
    pose = next(p for p in t["ego_pose"] if p["token"] == sd["ego_pose_token"])
    ann = next(a for a in t["sample_annotation"] if a["sample_token"] == sd["sample_token"] and a["size"] == [1.8, 4.5, 1.6])
    T_ge = pose_matrix(pose["translation"], pose["rotation"])
    T_ec = pose_matrix(cs["translation"], cs["rotation"])
    p_cam = np.linalg.inv(T_ec) @ np.linalg.inv(T_ge) @ np.array([*ann["translation"], 1.0])
    uv = np.array(cs["camera_intrinsic"]) @ p_cam[:3]
    u, v = uv[:2] / uv[2]
    assert frames[0][0].instance[int(round(v)), int(round(u))] == 1
    assert (sd["width"], sd["height"]) == (160, 90)
