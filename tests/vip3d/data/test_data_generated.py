"""The data side on a dataset from `simscenes generate` (slow: runs the simulator and renderer).

vip3d never imports simscenes: the generator runs as a separate process through its CLI.
"""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vip3d.data.config import CAMERA_NAMES, DataConfig
from vip3d.data.dataset import ClipDataset, FrameBuilder, scene_frames
from vip3d.data.ground_truth import GroundTruth
from vip3d.data.nuscenes_reader import NuScenesReader


def _lane_distance(points, frame):
    """Distance (n,) of ego-frame points (n, 2) to the nearest lane / connector vector of a frame."""
    pl, ok = frame.map_polylines[0].numpy(), frame.map_valid[0].numpy()
    lane = ok & (pl[..., 6] == 0)
    a, b = pl[..., 0:2][lane], pl[..., 2:4][lane]
    ab = b - a
    t = np.clip(((points[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0, 1)
    return np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=-1).min(axis=1)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    exe = Path(sys.executable).with_name("simscenes")
    if not exe.exists() and shutil.which("simscenes") is None:
        pytest.skip("simscenes CLI not installed")
    root = tmp_path_factory.mktemp("gen") / "ds"
    cmd = [str(exe) if exe.exists() else "simscenes", "generate", "--out", str(root), "--scenes", "2",
           "--preset", "mini", "--seed", "0", "--keyframes", "8", "--no-progress"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    return root


@pytest.mark.slow
def test_generated_dataset_reads_and_is_consistent(generated):
    reader = NuScenesReader(generated)
    assert len(reader.scenes) == 2 and all(len(s.sample_tokens) == 8 for s in reader.scenes)
    cfg = DataConfig(max_polylines=200, frame_cache_mb=0)
    assert len(ClipDataset(reader, "train", cfg)) + len(ClipDataset(reader, "val", cfg)) == 2 * 6
    ego_d = []
    for frame in scene_frames(reader, "all", cfg):
        ego_d.append(_lane_distance(np.zeros((1, 2)), frame)[0])
        b, ok = frame.gt_boxes[0].numpy(), frame.gt_valid[0].numpy()
        moving = ok & (np.hypot(b[:, 7], b[:, 8]) > 2.0) & (frame.gt_labels[0].numpy() == 0)
        d = np.arctan2(b[moving, 8], b[moving, 7]) - b[moving, 6]
        assert np.abs((d + np.pi) % (2 * np.pi) - np.pi).max(initial=0) < 0.05  # heading = motion
    assert max(ego_d) < 0.5  # the ego drives on a lane centreline of the HD map
    assert GroundTruth(reader).has_cues


@pytest.mark.slow
def test_generated_geometry_agrees_with_the_devkit(generated):
    nuscenes = pytest.importorskip("nuscenes.nuscenes",
                                   reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
    geometry_utils = pytest.importorskip("nuscenes.utils.geometry_utils",
                                         reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
    reader = NuScenesReader(generated)
    nusc = nuscenes.NuScenes(version=reader.version, dataroot=str(generated), verbose=False)
    token = reader.scenes[0].sample_tokens[3]
    frame = FrameBuilder(reader, DataConfig(gt_range_m=1e4, max_agents=200)).build(token)
    rows = {reader.instance_tokens[int(i)]: r for r, i in enumerate(frame.gt_instance[0, :int(frame.gt_valid.sum())])}
    checked = 0
    for n, channel in enumerate(CAMERA_NAMES):
        _, boxes, _ = nusc.get_sample_data(nusc.get("sample", token)["data"][channel],
                                           box_vis_level=geometry_utils.BoxVisibility.NONE)
        T_cam_ego = np.linalg.inv(frame.T_ego_cam[0, n].double().numpy())
        for box in boxes:
            inst = nusc.get("sample_annotation", box.token)["instance_token"]
            if inst in rows:
                centre = frame.gt_boxes[0, rows[inst], :3].double().numpy()
                np.testing.assert_allclose(T_cam_ego[:3, :3] @ centre + T_cam_ego[:3, 3], box.center, atol=1e-3)
                checked += 1
    assert checked > 0
